/* Unit tests of the DAQ firmware core against a scripted board (fake_board.c).  Each test
 * talks to the core as the host would (frames in, frames out) and ticks its ISR. */
#include <stdio.h>
#include <string.h>

#include "check.h"

#include "daqfw/board.h"
#include "daqfw/daq.h"
#include "fake_board.h"


static daq_t D;

typedef struct {
    uint8_t type;
    uint16_t seq, n, flags, len;
    uint32_t idx;
    uint8_t p[DAQ_MAX_PAYLOAD];
} rx_frame_t;

static rx_frame_t F[8192];
static size_t NF;
static uint16_t host_seq;
static uint16_t req_id;
static daq_decoder_t host_dec;

static daq_identity_t ident(void) { return fake_identity(); }

/* Device frames written to the link so far, decoded by a host-side decoder. */
static void collect(void) {
    size_t off = 0;
    while (off < fake.tx_len) {
        daq_frame_t f;
        bool got;
        off += daq_decoder_feed(&host_dec, fake.tx + off, fake.tx_len - off, &f, &got);
        if (got && NF < sizeof F / sizeof F[0]) {
            rx_frame_t *r = &F[NF++];
            r->type = f.type;
            r->seq = f.seq;
            r->idx = f.idx;
            r->n = f.n;
            r->flags = f.flags;
            r->len = f.len;
            memcpy(r->p, f.payload, f.len);
        }
    }
    fake.tx_len = 0;
}

static void clear_frames(void) { NF = 0; }

static void poll(void) {
    daq_poll(&D);
    collect();
}

static void host_send(uint8_t type, uint32_t idx, uint16_t n, const uint8_t *p, size_t len) {
    uint8_t wire[DAQ_MAX_ENCODED + 1];
    size_t k = daq_frame_encode(type, host_seq++, idx, n, 0, p, len, wire);
    fake_rx(wire, k);
}

static void cmd(uint8_t op, const uint8_t *args, size_t len) {
    uint8_t p[64];
    daq_put_u16(p, ++req_id);
    p[2] = op;
    p[3] = 0;
    if (len) memcpy(p + 4, args, len);
    host_send(DAQ_T_CMD, DAQ_NO_INDEX, 0, p, 4 + len);
    poll();
}

static int ack_result(uint8_t op) { /* the result of the last ACK for op, 99 if none */
    for (size_t i = NF; i-- > 0;)
        if (F[i].type == DAQ_T_ACK && F[i].p[2] == op) return (int8_t)F[i].p[3];
    return 99;
}

static const rx_frame_t *last_of(uint8_t type) {
    for (size_t i = NF; i-- > 0;)
        if (F[i].type == type) return &F[i];
    return NULL;
}

static size_t count_of(uint8_t type) {
    size_t c = 0;
    for (size_t i = 0; i < NF; i++) c += F[i].type == type;
    return c;
}

static void configure(uint16_t block, uint16_t wd, uint16_t delay, uint8_t ch) {
    uint8_t a[8];
    daq_put_u16(a, block);
    daq_put_u16(a + 2, wd);
    daq_put_u16(a + 4, delay);
    a[6] = ch;
    a[7] = 0;
    cmd(DAQ_OP_CONFIGURE, a, 8);
}

static void set_limits(int16_t code) {
    uint8_t a[12] = {0};
    daq_put_i16(a, code);
    daq_put_f32(a + 4, 100.0f);
    daq_put_f32(a + 8, 20.0f);
    cmd(DAQ_OP_SET_LIMITS, a, 12);
}

static void outputs(uint32_t tag, const int16_t *codes, uint16_t n) {
    uint8_t p[2 * 200];
    for (uint16_t i = 0; i < n; i++) daq_put_i16(p + 2 * i, codes[i]);
    host_send(DAQ_T_OUTPUT, tag, n, p, 2u * n);
}

static void heartbeat(uint32_t idx) { host_send(DAQ_T_HEARTBEAT, idx, 0, NULL, 0); }

/* n ticks of the sample ISR, 50 us apart, the DAC code written as a port does. */
static void ticks(unsigned n, int16_t c0, int16_t c1) {
    for (unsigned i = 0; i < n; i++) {
        int16_t adc[2] = {c0, c1};
        board_dac_write(daq_isr(&D, adc));
        fake.time_us += 50;
    }
}

static void boot(void) {
    fake_reset();
    fake.time_us = 1000000;
    daq_decoder_init(&host_dec);
    clear_frames();
    host_seq = 0;
    req_id = 0;
    daq_identity_t id = ident();
    daq_init(&D, &id);
}

/* configure, limits, start: streaming from the current counter */
static void stream(uint16_t block, uint16_t wd, uint16_t delay) {
    configure(block, wd, delay, 2);
    set_limits(DAQ_CODE_MAX);
    cmd(DAQ_OP_START, NULL, 0);
    clear_frames();
}

static uint32_t data_u32(const rx_frame_t *f, size_t off) { return daq_get_u32(f->p + off); }

/* ------------------------------------------------------------------------------ tests */
static void test_crc_and_cobs(void) {
    CHECK(daq_crc16((const uint8_t *)"123456789", 9, 0xFFFF) == 0x6F91);
    uint8_t in[700], enc[720], dec[720];
    uint32_t x = 1;
    for (size_t n = 0; n < 700; n++) {
        for (size_t i = 0; i < n; i++) {
            x = x * 1103515245u + 12345u;
            in[i] = (x >> 16) % 4 == 0 ? 0 : (uint8_t)(x >> 8 | 1);
        }
        size_t k = daq_cobs_encode(in, n, enc);
        CHECK(k <= DAQ_COBS_MAX(n));
        CHECK(memchr(enc, 0, k) == NULL);
        memcpy(dec, enc, k);
        int32_t r = daq_cobs_decode_inplace(dec, k);
        CHECK(r == (int32_t)n && memcmp(dec, in, n) == 0);
    }
    /* the minimal form: 254 non-zero bytes are one 0xFF group, no trailing code byte */
    memset(in, 0x11, 254);
    CHECK(daq_cobs_encode(in, 254, enc) == 255 && enc[0] == 0xFF);
    enc[255] = 0x01; /* ... and the decoder also takes the non-minimal form */
    CHECK(daq_cobs_decode_inplace(enc, 256) == 254);
    uint8_t bad[] = {0x05, 0x01, 0x02};
    CHECK(daq_cobs_decode_inplace(bad, 3) == -1);
}

static void test_doc_examples(void) {
    /* docs/daq-protocol.md section 1 (HEARTBEAT) and 2 (DATA), byte for byte */
    static const uint8_t hb_raw[] = {0x01, 0x06, 0x02, 0x01, 0x0d, 0x0c, 0x0b,
                                     0x0a, 0x00, 0x00, 0x03, 0x00, 0x12, 0xba};
    static const uint8_t hb_wire[] = {0x09, 0x01, 0x06, 0x02, 0x01, 0x0d, 0x0c, 0x0b,
                                      0x0a, 0x01, 0x02, 0x03, 0x03, 0x12, 0xba, 0x00};
    uint8_t out[DAQ_MAX_ENCODED + 1], raw[DAQ_MAX_FRAME];
    CHECK(daq_frame_raw(DAQ_T_HEARTBEAT, 0x0102, 0x0A0B0C0D, 0, 3, NULL, 0, raw) == 14);
    CHECK(memcmp(raw, hb_raw, 14) == 0);
    size_t k = daq_frame_encode(DAQ_T_HEARTBEAT, 0x0102, 0x0A0B0C0D, 0, 3, NULL, 0, out);
    CHECK(k == sizeof hb_wire && memcmp(out, hb_wire, k) == 0);
    daq_decoder_t dec;
    daq_decoder_init(&dec);
    daq_frame_t f;
    bool got = false;
    size_t used = 0;
    for (size_t i = 0; i < sizeof hb_wire && !got; i++) used += daq_decoder_feed(&dec, hb_wire + i, 1, &f, &got);
    CHECK(got && used == sizeof hb_wire && f.type == DAQ_T_HEARTBEAT && f.seq == 0x0102);
    CHECK(f.idx == 0x0A0B0C0D && f.flags == 3 && f.len == 0);
    static const uint8_t data_raw[] = {
        0x01, 0x01, 0x07, 0x00, 0xe8, 0x03, 0x00, 0x00, 0x02, 0x00, 0x13, 0x00, 0x02, 0x00,
        0xe5, 0x03, 0x00, 0x00, 0xe7, 0x03, 0x00, 0x00, 0x33, 0xb3, 0x00, 0x00, 0xd2, 0x04,
        0xfb, 0xff, 0xff, 0x7f, 0x2b, 0x26};
    uint8_t pl[20];
    pl[0] = 2;
    pl[1] = 0;
    daq_put_u32(pl + 2, 997);
    daq_put_u32(pl + 6, 999);
    daq_put_i16(pl + 10, -19661);
    daq_put_i16(pl + 12, 0);
    daq_put_i16(pl + 14, 1234);
    daq_put_i16(pl + 16, -5);
    daq_put_i16(pl + 18, 32767);
    uint16_t fl = DAQ_F_ARMED | DAQ_F_STREAMING | DAQ_F_ECHO_VALID;
    CHECK(daq_frame_raw(DAQ_T_DATA, 7, 1000, 2, fl, pl, 20, raw) == sizeof data_raw);
    CHECK(memcmp(raw, data_raw, sizeof data_raw) == 0);
}

static void test_decoder_resync_and_counts(void) {
    daq_decoder_t dec;
    daq_decoder_init(&dec);
    uint8_t buf[4096];
    size_t n = 0;
    uint8_t w[DAQ_MAX_ENCODED + 1];
    size_t k = daq_frame_encode(DAQ_T_HEARTBEAT, 1, 5, 0, 0, NULL, 0, w);
    memcpy(buf + n, w, k), n += k;                                    /* good */
    const char noise[] = "boot banner\r\n";
    memcpy(buf + n, noise, sizeof noise - 1), n += sizeof noise - 1; /* noise then a delimiter */
    buf[n++] = 0;
    buf[n++] = 0; /* empty frame: ignored */
    memcpy(buf + n, w, k);
    buf[n + 5] ^= 0x40, n += k; /* CRC error */
    for (int i = 0; i < 600; i++) buf[n++] = 0x55; /* oversize run */
    buf[n++] = 0;
    uint8_t raw[DAQ_MAX_FRAME];
    size_t r = daq_frame_raw(DAQ_T_HEARTBEAT, 2, 6, 0, 0, NULL, 0, raw);
    raw[0] = 2; /* wrong version, CRC recomputed */
    daq_put_u16(raw + 12, daq_crc16(raw, 12, 0xFFFF));
    n += daq_frame_wrap(raw, r, buf + n);
    uint8_t shortf[] = {0x03, 0x01, 0x02, 0x00};
    memcpy(buf + n, shortf, 4), n += 4;
    memcpy(buf + n, w, k), n += k; /* good again */
    unsigned got_n = 0;
    for (size_t off = 0; off < n;) { /* fed in uneven pieces */
        size_t piece = (off % 7) + 1;
        if (piece > n - off) piece = n - off;
        size_t done = 0;
        while (done < piece) {
            daq_frame_t f;
            bool got;
            done += daq_decoder_feed(&dec, buf + off + done, piece - done, &f, &got);
            if (got) got_n++;
        }
        off += piece;
    }
    daq_decoder_stats_t *st = &dec.st;
    CHECK(got_n == 2 && st->frames == 2);
    CHECK(st->crc_errors == 1);
    CHECK(st->cobs_errors + st->malformed == 3); /* the banner, the version, the short frame */
    CHECK(st->oversize == 1 && st->resyncs == 5);
}

static void test_power_on_and_heartbeat(void) {
    boot();
    CHECK(fake.dac == DAQ_CODE_MIN && !fake.hv && fake.dac_writes >= 1);
    daq_poll(&D);
    CHECK(fake.tx_len > 0 && fake.tx[0] == 0x00); /* the leading delimiter */
    collect();
    CHECK(count_of(DAQ_T_HEARTBEAT) == 1);
    fake.time_us += 50000;
    poll();
    CHECK(count_of(DAQ_T_HEARTBEAT) == 1); /* every 100 ms, not more */
    fake.time_us += 50001;
    poll();
    CHECK(count_of(DAQ_T_HEARTBEAT) == 2);
    const rx_frame_t *h = last_of(DAQ_T_HEARTBEAT);
    CHECK(h && h->flags == 0 && h->seq == 1);
}

static void test_identify(void) {
    boot();
    cmd(DAQ_OP_IDENTIFY, NULL, 0);
    size_t i_id = NF, i_ack = NF; /* the ID frame, then the ACK */
    for (size_t i = 0; i < NF; i++) {
        if (F[i].type == DAQ_T_ID && i_id == NF) i_id = i;
        if (F[i].type == DAQ_T_ACK && i_ack == NF) i_ack = i;
    }
    CHECK(i_id < i_ack && i_ack < NF);
    const rx_frame_t *id = last_of(DAQ_T_ID);
    CHECK(id && id->len == 44 + 16 && id->p[0] == 1 && id->p[1] == 2);
    CHECK(id && daq_get_u32(id->p + 4) == 20000 && daq_get_u16(id->p + 8) == 100);
    CHECK(id && daq_get_u16(id->p + 10) == 64 && daq_get_u32(id->p + 12) == 7);
    CHECK(id && daq_get_i16(id->p + 24) == DAQ_CODE_MAX && memcmp(id->p + 28, "unit-test", 9) == 0);
    CHECK(ack_result(DAQ_OP_IDENTIFY) == DAQ_R_OK && daq_get_u16(last_of(DAQ_T_ACK)->p) == req_id);
}

static void test_configure_and_refusals(void) {
    boot();
    configure(500, 50, 0, 2);
    CHECK(ack_result(DAQ_OP_CONFIGURE) == DAQ_R_BAD_ARGS);
    configure(4, 0, 0, 2);
    CHECK(ack_result(DAQ_OP_CONFIGURE) == DAQ_R_BAD_ARGS); /* the watchdog cannot be off */
    configure(4, 50, 65, 2);
    CHECK(ack_result(DAQ_OP_CONFIGURE) == DAQ_R_BAD_ARGS);
    configure(4, 50, 2, 3);
    CHECK(ack_result(DAQ_OP_CONFIGURE) == DAQ_R_BAD_ARGS);
    uint8_t shortargs[3] = {1, 0, 1};
    cmd(DAQ_OP_CONFIGURE, shortargs, 3);
    CHECK(ack_result(DAQ_OP_CONFIGURE) == DAQ_R_BAD_ARGS);
    configure(4, 100, 3, 1);
    CHECK(ack_result(DAQ_OP_CONFIGURE) == DAQ_R_OK);
    CHECK(D.block_samples == 4 && D.watchdog_ms == 100 && D.output_delay == 3 && D.channels == 1);
    cmd(0x7F, NULL, 0);
    CHECK(ack_result(0x7F) == DAQ_R_UNKNOWN_OPCODE);
    cmd(DAQ_OP_ARM, NULL, 0);
    CHECK(ack_result(DAQ_OP_ARM) == DAQ_R_BAD_STATE && !fake.hv); /* no limits yet */
    set_limits(DAQ_CODE_MIN - 0);
    CHECK(ack_result(DAQ_OP_SET_LIMITS) == DAQ_R_OK);
    cmd(DAQ_OP_START, NULL, 0);
    configure(8, 100, 3, 2);
    CHECK(ack_result(DAQ_OP_CONFIGURE) == DAQ_R_BAD_STATE && D.block_samples == 4);
    /* a frame of a device type, a short CMD and a bad OUTPUT length: counted, ignored */
    uint32_t before = D.rx_errors;
    host_send(DAQ_T_STATUS, 0, 0, NULL, 0);
    uint8_t two[2] = {1, 0};
    host_send(DAQ_T_CMD, 0, 0, two, 2);
    host_send(DAQ_T_OUTPUT, 0, 3, two, 2);
    poll();
    CHECK(D.rx_errors == before + 3);
}

static void test_limits_and_arm(void) {
    boot();
    daq_identity_t id = ident();
    id.dac_abs_max_code = 16383;
    daq_init(&D, &id);
    set_limits(16384);
    CHECK(ack_result(DAQ_OP_SET_LIMITS) == DAQ_R_ABOVE_LIMIT && !D.limits_set);
    set_limits(DAQ_CODE_MIN + 0);
    set_limits(-32768);
    CHECK(ack_result(DAQ_OP_SET_LIMITS) == DAQ_R_OK);
    set_limits(0);
    CHECK(ack_result(DAQ_OP_SET_LIMITS) == DAQ_R_OK && D.limit_code == 0);
    clear_frames();
    cmd(DAQ_OP_ARM, NULL, 0);
    CHECK(ack_result(DAQ_OP_ARM) == DAQ_R_OK && fake.hv && fake.dac == DAQ_CODE_MIN);
    CHECK(NF >= 2 && F[NF - 2].type == DAQ_T_ACK && F[NF - 1].type == DAQ_T_STATUS);
    const rx_frame_t *s = last_of(DAQ_T_STATUS);
    CHECK(s && (s->flags & (DAQ_F_ARMED | DAQ_F_LIMITS_SET)) == (DAQ_F_ARMED | DAQ_F_LIMITS_SET));
    CHECK(s && s->len == 32 && daq_get_i16(s->p + 26) == 0 && daq_get_u16(s->p + 28) == 50);
    cmd(DAQ_OP_DISARM, NULL, 0);
    CHECK(!fake.hv && fake.dac == DAQ_CODE_MIN && !(last_of(DAQ_T_STATUS)->flags & DAQ_F_ARMED));
    CHECK(fake.irq_depth == 0 && fake.irq_unbalanced == 0);
}

static void test_stream_blocks_and_counter(void) {
    boot();
    ticks(37, 0, 0); /* the counter runs before START */
    stream(4, 500, 0);
    ticks(12, 100, -200);
    poll();
    CHECK(count_of(DAQ_T_DATA) == 3);
    const rx_frame_t *d0 = &F[0];
    CHECK(d0->type == DAQ_T_DATA && d0->idx == 37 && d0->n == 4 && d0->len == 12 + 16);
    CHECK(d0->p[0] == 2 && daq_get_i16(d0->p + 12) == 100 && daq_get_i16(d0->p + 14) == -200);
    CHECK((d0->flags & DAQ_F_STREAMING) && !(d0->flags & DAQ_F_ECHO_VALID));
    CHECK(F[1].idx == 41 && F[2].idx == 45 && F[1].seq == (uint16_t)(F[0].seq + 1));
    cmd(DAQ_OP_STOP, NULL, 0);
    ticks(10, 0, 0);
    clear_frames();
    poll();
    CHECK(count_of(DAQ_T_DATA) == 0);
    cmd(DAQ_OP_START, NULL, 0); /* restarts at the current counter: 37 + 12 + 10 */
    ticks(4, 0, 0);
    poll();
    CHECK(last_of(DAQ_T_DATA) && last_of(DAQ_T_DATA)->idx == 59);
}

static void test_playout_delay_and_echo(void) {
    boot();
    stream(4, 500, 3);
    cmd(DAQ_OP_ARM, NULL, 0);
    clear_frames();
    uint32_t k0 = D.counter;
    /* answer every sample t with code 1000 + t, right after it (the host keeps up) */
    for (uint32_t t = k0; t < k0 + 40; t++) {
        ticks(1, 0, 0);
        int16_t c = (int16_t)(1000 + (t - k0));
        outputs(t, &c, 1);
        poll();
        if (t >= k0 + 3) CHECK(fake.dac == (int16_t)(1000 + (t - 3 - k0)));
    }
    const rx_frame_t *d = last_of(DAQ_T_DATA);
    CHECK(d && (d->flags & DAQ_F_ECHO_VALID));
    CHECK(d && data_u32(d, 6) - data_u32(d, 2) == 3); /* applied index - tag = D */
    CHECK(d && daq_get_i16(d->p + 10) == (int16_t)(1000 + data_u32(d, 2) - k0));
    CHECK(D.isr_late + D.main_late == 0 && !(d->flags & DAQ_F_OUTPUT_LATE));
    /* disarmed: the DAC stays at 0 V but outputs are still applied and echoed */
    cmd(DAQ_OP_DISARM, NULL, 0);
    uint32_t t = D.counter;
    ticks(1, 0, 0);
    int16_t c = 5000;
    outputs(t, &c, 1);
    poll();
    ticks(8, 0, 0);
    poll();
    d = last_of(DAQ_T_DATA);
    CHECK(fake.dac == DAQ_CODE_MIN && d && data_u32(d, 2) == t && data_u32(d, 6) == t + 3);
}

static void test_late_superseded_and_stale(void) {
    boot();
    stream(4, 500, 2);
    uint32_t k0 = D.counter;
    ticks(10, 0, 0); /* samples k0..k0+9; slots up to k0+9 passed with nothing queued */
    int16_t c[3] = {10, 20, 30};
    outputs(k0 + 5, c, 3); /* all three are due (tags + 2 <= k0 + 10): the newest wins */
    poll();
    ticks(1, 0, 0);
    CHECK(D.applied_tag == k0 + 7 && D.applied_idx == k0 + 10);
    CHECK(D.isr_late == 3); /* two superseded, the applied one missed its slot */
    outputs(k0 + 6, c, 1); /* not newer than the applied output: dropped on arrival */
    poll();
    CHECK(D.main_late == 1);
    ticks(3, 0, 0);
    poll();
    const rx_frame_t *d = last_of(DAQ_T_DATA);
    CHECK(d && (d->flags & DAQ_F_OUTPUT_LATE));
    ticks(4, 0, 0);
    clear_frames();
    poll();
    d = last_of(DAQ_T_DATA);
    CHECK(d && !(d->flags & DAQ_F_OUTPUT_LATE)); /* "since the previous DATA frame" */
}

static void test_clamp_to_limits(void) {
    boot();
    configure(4, 500, 0, 2);
    set_limits(1000);
    cmd(DAQ_OP_START, NULL, 0);
    cmd(DAQ_OP_ARM, NULL, 0);
    clear_frames();
    ticks(1, 0, 0);
    int16_t c = 30000;
    outputs(D.counter - 1, &c, 1);
    poll();
    ticks(1, 0, 0);
    CHECK(fake.dac == 1000 && D.clamped == 1);
    c = -32768 + 0;
    int16_t below = DAQ_CODE_MIN;
    outputs(D.counter - 1, &below, 1);
    poll();
    ticks(3, 0, 0);
    poll();
    CHECK(fake.dac == DAQ_CODE_MIN);
    CHECK(last_of(DAQ_T_DATA) && (last_of(DAQ_T_DATA)->flags & DAQ_F_OUTPUT_CLAMPED));
}

static void test_watchdog(void) {
    boot();
    stream(4, 50, 0);
    cmd(DAQ_OP_ARM, NULL, 0);
    ticks(1, 0, 0);
    int16_t c = 2000;
    outputs(D.counter - 1, &c, 1);
    poll();
    ticks(1, 0, 0);
    CHECK(fake.hv && fake.dac == 2000);
    clear_frames();
    /* the host goes quiet: 50 ms of ticks and polls, then one more */
    for (int i = 0; i < 999; i++) {
        ticks(1, 0, 0);
        if (i % 4 == 0) poll();
    }
    CHECK(fake.hv && !D.tripped);
    ticks(2, 0, 0);
    poll();
    CHECK(!fake.hv && fake.dac == DAQ_CODE_MIN && D.tripped && D.watchdog_trips == 1);
    const rx_frame_t *s = last_of(DAQ_T_STATUS);
    CHECK(s && (s->flags & DAQ_F_WATCHDOG_TRIPPED) && daq_get_u16(s->p) == 1);
    CHECK(D.streaming); /* it keeps streaming */
    ticks(4, 0, 0);
    poll();
    CHECK(last_of(DAQ_T_DATA)->flags & DAQ_F_WATCHDOG_TRIPPED);
    cmd(DAQ_OP_ARM, NULL, 0); /* ARM clears the latch */
    CHECK(fake.hv && !D.tripped && !(last_of(DAQ_T_STATUS)->flags & DAQ_F_WATCHDOG_TRIPPED));
    /* the ISR trips on its own when the main loop does not run */
    clear_frames();
    fake.time_us += 50001;
    ticks(1, 0, 0);
    CHECK(!fake.hv && D.tripped && D.watchdog_trips == 2);
    poll();
    CHECK(count_of(DAQ_T_STATUS) >= 1);
    /* heartbeats feed it */
    cmd(DAQ_OP_ARM, NULL, 0);
    for (int i = 0; i < 20; i++) {
        fake.time_us += 20000;
        heartbeat(D.counter - 1);
        poll();
    }
    CHECK(fake.hv && D.watchdog_trips == 2);
    CHECK(fake.irq_depth == 0 && fake.irq_unbalanced == 0);
}

static void test_status_period_and_saturation(void) {
    boot();
    stream(20, 500, 0);
    poll();
    size_t s0 = count_of(DAQ_T_STATUS);
    for (int i = 0; i < 5000; i++) { /* 250 ms */
        ticks(1, 0, 0);
        if (i % 20 == 19) poll();
    }
    CHECK(count_of(DAQ_T_STATUS) - s0 == 1);
    clear_frames();
    ticks(19, 0, DAQ_CODE_MIN); /* the monitor at 0 V sits on its low code: not saturation */
    ticks(1, DAQ_CODE_MAX, 0);
    ticks(20, 5, DAQ_CODE_MAX);
    poll();
    CHECK(count_of(DAQ_T_DATA) == 2);
    CHECK((F[0].flags & DAQ_F_ADC_SATURATED) && !(F[1].flags & DAQ_F_ADC_SATURATED));
}

static void test_overruns(void) {
    boot();
    stream(4, 500, 0);
    poll();
    /* the ISR's ring fills when the main loop does not run */
    ticks(4 * (DAQ_BLOCK_RING + 3), 0, 0);
    poll();
    CHECK(count_of(DAQ_T_DATA) == DAQ_BLOCK_RING && D.isr_overruns == 3);
    ticks(4, 0, 0);
    poll();
    const rx_frame_t *d = last_of(DAQ_T_DATA);
    CHECK(d && (d->flags & DAQ_F_TX_OVERRUN) && d->idx == F[0].idx + 4 * (DAQ_BLOCK_RING + 3));
    /* the link does not take bytes: the staging buffer fills, DATA frames are dropped */
    clear_frames();
    fake.tx_room = 0;
    for (int i = 0; i < 200; i++) {
        ticks(4, 0, 0);
        poll();
    }
    CHECK(D.main_overruns > 0);
    fake.tx_room = FAKE_LINK_SIZE;
    ticks(4, 0, 0);
    poll();
    ticks(4, 0, 0);
    poll();
    d = last_of(DAQ_T_DATA);
    int overrun_seen = 0;
    for (size_t i = 0; i < NF; i++) overrun_seen |= F[i].type == DAQ_T_DATA && (F[i].flags & DAQ_F_TX_OVERRUN);
    CHECK(overrun_seen && d && !(d->flags & DAQ_F_TX_OVERRUN));
    cmd(DAQ_OP_GET_STATUS, NULL, 0);
    const rx_frame_t *s = last_of(DAQ_T_STATUS);
    CHECK(s && daq_get_u32(s->p + 20) == D.isr_overruns + D.main_overruns);
}

static void test_counter_wrap(void) {
    boot();
    D.counter = 0xFFFFFFF0u;
    stream(4, 500, 2);
    cmd(DAQ_OP_ARM, NULL, 0);
    for (int i = 0; i < 40; i++) {
        ticks(1, 0, 0);
        int16_t c = (int16_t)(100 + i);
        outputs(D.counter - 1, &c, 1);
        poll();
    }
    CHECK(D.counter == 0x00000018u);
    CHECK(D.isr_late + D.main_late == 0 && D.applied_idx - D.applied_tag == 2);
    CHECK(fake.dac == 100 + 37);
}

static void test_link_down_fault_and_gate(void) {
    boot();
    stream(4, 500, 0);
    cmd(DAQ_OP_ARM, NULL, 0);
    daq_link_down(&D);
    CHECK(!fake.hv && !D.streaming && !D.armed && D.watchdog_trips == 0);
    cmd(DAQ_OP_ARM, NULL, 0);
    daq_fault(&D);
    poll();
    CHECK(!fake.hv && (last_of(DAQ_T_STATUS)->flags & DAQ_F_FAULT));
    cmd(DAQ_OP_ARM, NULL, 0);
    CHECK(ack_result(DAQ_OP_ARM) == DAQ_R_BAD_STATE && !fake.hv);
    /* the host-paced gate: the output of slot s waits for the host's answer to s - D */
    boot();
    stream(4, 500, 2);
    uint32_t need;
    int16_t adc[2] = {0, 0};
    daq_isr_sample(&D, adc);
    CHECK(daq_host_answered(&D, &need)); /* s - D is before the stream */
    daq_isr_output(&D);
    daq_isr_sample(&D, adc);
    daq_isr_output(&D);
    daq_isr_sample(&D, adc);
    CHECK(!daq_host_answered(&D, &need) && need == D.stream_first);
    heartbeat(need);
    poll();
    CHECK(daq_host_answered(&D, &need));
    daq_isr_flush_block(&D);
    poll();
    CHECK(last_of(DAQ_T_DATA) && last_of(DAQ_T_DATA)->n == 3);
    CHECK(daq_poll_due_us(&D, fake.time_us) <= DAQ_STATUS_PERIOD_US);
}

static bool clean_irq(void) { return fake.irq_depth == 0 && fake.irq_unbalanced == 0; }

int main(void) {
    static const test_case_t tests[] = {
        {"crc_and_cobs", test_crc_and_cobs},
        {"doc_examples", test_doc_examples},
        {"decoder_resync_and_counts", test_decoder_resync_and_counts},
        {"power_on_and_heartbeat", test_power_on_and_heartbeat},
        {"identify", test_identify},
        {"configure_and_refusals", test_configure_and_refusals},
        {"limits_and_arm", test_limits_and_arm},
        {"stream_blocks_and_counter", test_stream_blocks_and_counter},
        {"playout_delay_and_echo", test_playout_delay_and_echo},
        {"late_superseded_and_stale", test_late_superseded_and_stale},
        {"clamp_to_limits", test_clamp_to_limits},
        {"watchdog", test_watchdog},
        {"status_period_and_saturation", test_status_period_and_saturation},
        {"overruns", test_overruns},
        {"counter_wrap", test_counter_wrap},
        {"link_down_fault_and_gate", test_link_down_fault_and_gate},
    };
    return run_tests("firmware unit tests", tests, sizeof tests / sizeof tests[0], clean_irq);
}
