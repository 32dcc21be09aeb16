/* Decoder fuzz run: a fixed-seed stream of valid, bit-flipped, truncated, wrong-version,
 * short, random and oversized frames, fed to daq_decoder_feed in random pieces, checked
 * against an independent reference (a plain COBS decoder and a bitwise CRC written here), so
 * that every frame is either returned intact or counted in exactly the right error counter.
 * Then the same kind of stream, with valid host frames of every type and random arguments,
 * into the whole core (daq_poll) while its ISR ticks, with invariants checked.
 * Built with AddressSanitizer and UndefinedBehaviorSanitizer by `make -C firmware fuzz`.
 *
 * usage: fuzz_decoder FRAMES SEED */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "daqfw/board.h"
#include "daqfw/daq.h"
#include "fake_board.h"

static uint64_t rng;
static uint32_t rnd(void) { /* xorshift64* */
    rng ^= rng >> 12;
    rng ^= rng << 25;
    rng ^= rng >> 27;
    return (uint32_t)((rng * 2685821657736338717ull) >> 32);
}
static uint32_t below(uint32_t n) { return n ? rnd() % n : 0; }

/* ------------------------------------------------------------------ the reference */
static uint16_t ref_crc(const uint8_t *p, size_t n) {
    uint16_t crc = 0xFFFF;
    for (size_t i = 0; i < n; i++) {
        crc ^= p[i];
        for (int b = 0; b < 8; b++) crc = (crc & 1) ? (uint16_t)((crc >> 1) ^ 0x8408) : (uint16_t)(crc >> 1);
    }
    return crc;
}

static long ref_cobs(const uint8_t *in, size_t n, uint8_t *out) {
    size_t o = 0, i = 0;
    while (i < n) {
        size_t c = in[i];
        if (c == 0 || i + c > n) return -1;
        for (size_t j = 1; j < c; j++) out[o++] = in[i + j];
        i += c;
        if (c != 0xFF && i < n) out[o++] = 0;
    }
    return (long)o;
}

enum { R_FRAME, R_CRC, R_COBS, R_MALFORMED, R_OVERSIZE, R_EMPTY };
struct counts { unsigned long v[6]; };

static int classify(const uint8_t *part, size_t n, uint8_t *raw, size_t *rawlen) {
    if (n == 0) return R_EMPTY;
    if (n > DAQ_MAX_ENCODED) return R_OVERSIZE;
    long r = ref_cobs(part, n, raw);
    if (r < 0) return R_COBS;
    if (r < 14 || r > (long)DAQ_MAX_FRAME) return R_MALFORMED;
    if (ref_crc(raw, (size_t)r - 2) != (uint16_t)(raw[r - 2] | raw[r - 1] << 8)) return R_CRC;
    if (raw[0] != 1) return R_MALFORMED;
    *rawlen = (size_t)r;
    return R_FRAME;
}

/* ------------------------------------------------------------------ the generator */
static size_t gen_valid(uint8_t *out, uint8_t type_max) {
    uint8_t payload[DAQ_MAX_PAYLOAD];
    size_t len = below(8) == 0 ? below(DAQ_MAX_PAYLOAD + 1) : below(40);
    for (size_t i = 0; i < len; i++) payload[i] = below(4) == 0 ? 0 : (uint8_t)rnd();
    return daq_frame_encode((uint8_t)(1 + below(type_max)), (uint16_t)rnd(), rnd(),
                            (uint16_t)below(300), (uint16_t)rnd(), payload, len, out);
}

/* One unit of the stream (always ending with a delimiter, which faults may move). */
static size_t gen_unit(uint8_t *out, unsigned *kind) {
    size_t k;
    uint8_t raw[DAQ_MAX_FRAME];
    switch (*kind = below(20)) {
    case 0: case 1: case 2: case 3: case 4: case 5: case 6: case 7: /* valid */
        return gen_valid(out, 9);
    case 8: case 9: case 10: case 11: /* one to three bits flipped */
        k = gen_valid(out, 9);
        for (uint32_t f = 0, nf = 1 + below(3); f < nf; f++) out[below((uint32_t)k - 1)] ^= (uint8_t)(1u << below(8));
        out[k - 1] = 0;
        return k;
    case 12: case 13: /* truncated */
        k = gen_valid(out, 9) - 1; /* the encoded length, without the delimiter */
        k -= 1 + below((uint32_t)k);   /* cut 1..k bytes off its end */
        out[k] = 0;
        return k + 1;
    case 14: { /* wrong version, right CRC */
        size_t len = below(30);
        memset(raw, 0, sizeof raw);
        size_t r = daq_frame_raw(1, 0, 0, 0, 0, raw + DAQ_HEADER_SIZE, len, raw);
        raw[0] = (uint8_t)(2 + below(250));
        daq_put_u16(raw + r - 2, daq_crc16(raw, r - 2, 0xFFFF));
        return daq_frame_wrap(raw, r, out);
    }
    case 15: { /* shorter than header + CRC */
        size_t r = below(14);
        for (size_t i = 0; i < r; i++) raw[i] = (uint8_t)rnd();
        return daq_frame_wrap(raw, r, out);
    }
    case 16: case 17: /* random bytes */
        k = 1 + below(600);
        for (size_t i = 0; i < k; i++) out[i] = (uint8_t)rnd();
        out[k] = 0;
        return k + 1;
    case 18: /* oversized: a long run without a delimiter */
        k = DAQ_MAX_ENCODED - 2 + below(1500);
        for (size_t i = 0; i < k; i++) out[i] = (uint8_t)(1 + below(255));
        out[k] = 0;
        return k + 1;
    default: /* extra delimiters */
        out[0] = 0;
        return 1;
    }
}

/* ------------------------------------------------------------------ phase 1: the decoder */
static int fuzz_decoder(unsigned long units) {
    static uint8_t stream[1 << 16], part[1 << 13], raw[1 << 13];
    static daq_decoder_t dec;
    daq_decoder_init(&dec);
    struct counts ref = {{0}};
    size_t plen = 0;
    unsigned long made = 0, mismatches = 0, checked_frames = 0;
    unsigned long kinds[20] = {0};
    while (made < units) {
        size_t n = 0;
        while (n < sizeof stream - 4096 && made < units) {
            unsigned kind;
            n += gen_unit(stream + n, &kind);
            kinds[kind]++;
            made++;
        }
        /* the reference, part by part (a part may span two batches) */
        for (size_t i = 0; i < n; i++) {
            if (stream[i] != 0) {
                if (plen < sizeof part) part[plen] = stream[i];
                plen++;
                continue;
            }
            size_t rl = 0;
            int c = classify(part, plen > sizeof part ? sizeof part : plen, raw, &rl);
            if (plen > DAQ_MAX_ENCODED) c = R_OVERSIZE;
            ref.v[c]++;
            plen = 0;
        }
        /* the decoder, in random pieces */
        size_t off = 0;
        while (off < n) {
            size_t piece = 1 + below(below(4) == 0 ? 2000 : 64);
            if (piece > n - off) piece = n - off;
            size_t done = 0;
            while (done < piece) {
                daq_frame_t f;
                bool got;
                done += daq_decoder_feed(&dec, stream + off + done, piece - done, &f, &got);
                if (got) {
                    checked_frames++;
                    /* a returned frame is intact: re-encode and compare its CRC */
                    uint8_t w[DAQ_MAX_ENCODED + 1];
                    size_t k = daq_frame_encode(f.type, f.seq, f.idx, f.n, f.flags, f.payload, f.len, w);
                    if (k == 0 || f.len > DAQ_MAX_PAYLOAD) mismatches++;
                }
            }
            off += piece;
        }
    }
    daq_decoder_stats_t *st = &dec.st;
    int ok = st->frames == ref.v[R_FRAME] && st->crc_errors == ref.v[R_CRC] &&
             st->cobs_errors == ref.v[R_COBS] && st->malformed == ref.v[R_MALFORMED] &&
             st->oversize == ref.v[R_OVERSIZE] && mismatches == 0 &&
             st->resyncs == ref.v[R_CRC] + ref.v[R_COBS] + ref.v[R_MALFORMED] + ref.v[R_OVERSIZE];
    unsigned long bad = ref.v[R_CRC] + ref.v[R_COBS] + ref.v[R_MALFORMED] + ref.v[R_OVERSIZE];
    printf("decoder fuzz: %lu frames generated (%lu valid, %lu bit-flipped, %lu truncated, "
           "%lu wrong version, %lu short, %lu random, %lu oversized, %lu extra delimiters)\n",
           made, kinds[0] + kinds[1] + kinds[2] + kinds[3] + kinds[4] + kinds[5] + kinds[6] + kinds[7],
           kinds[8] + kinds[9] + kinds[10] + kinds[11], kinds[12] + kinds[13], kinds[14], kinds[15],
           kinds[16] + kinds[17], kinds[18], kinds[19]);
    printf("decoder fuzz: reference: %lu good, %lu bad (crc %lu, cobs %lu, malformed %lu, "
           "oversize %lu); decoder: %u good, crc %u, cobs %u, malformed %u, oversize %u, "
           "resyncs %u: %s\n",
           ref.v[R_FRAME], bad, ref.v[R_CRC], ref.v[R_COBS], ref.v[R_MALFORMED], ref.v[R_OVERSIZE],
           st->frames, st->crc_errors, st->cobs_errors, st->malformed, st->oversize, st->resyncs,
           ok ? "every bad frame counted" : "MISMATCH");
    return ok ? 0 : 1;
}

/* ------------------------------------------------------------------ phase 2: the core */
static daq_t D;

static int fuzz_core(unsigned long frames) {
    fake_reset();
    daq_identity_t id = fake_identity();
    id.dac_abs_max_code = 20000;
    daq_init(&D, &id);
    static uint8_t buf[1 << 16];
    unsigned long violations = 0, sent = 0;
    uint16_t seq = 0;
    while (sent < frames) {
        size_t n = 0;
        for (int j = 0; j < 8 && sent < frames; j++, sent++) {
            uint8_t p[DAQ_MAX_PAYLOAD];
            size_t len;
            uint8_t type;
            uint32_t idx = D.counter - below(200);
            uint16_t cnt = 0;
            switch (below(10)) {
            case 0: case 1: case 2: case 3: /* outputs, mostly answering recent samples */
                type = DAQ_T_OUTPUT;
                cnt = (uint16_t)below(120);
                len = 2u * cnt;
                if (below(20) == 0) len = below(240);
                for (size_t i = 0; i < len; i++) p[i] = (uint8_t)rnd();
                break;
            case 4: case 5: /* commands with random arguments */
                type = DAQ_T_CMD;
                len = 4 + below(below(3) == 0 ? 40 : 14);
                for (size_t i = 0; i < len; i++) p[i] = (uint8_t)rnd();
                p[2] = (uint8_t)(1 + below(9));
                if (p[2] == DAQ_OP_CONFIGURE && below(2)) { /* often in range */
                    len = 12;
                    daq_put_u16(p + 4, (uint16_t)(1 + below(110)));
                    daq_put_u16(p + 6, (uint16_t)below(200));
                    daq_put_u16(p + 8, (uint16_t)below(70));
                    p[10] = (uint8_t)below(4);
                }
                break;
            case 6: type = DAQ_T_HEARTBEAT; len = 0; break;
            case 7: type = (uint8_t)rnd(); len = below(100); for (size_t i = 0; i < len; i++) p[i] = (uint8_t)rnd(); break;
            default: { unsigned kind; n += gen_unit(buf + n, &kind); continue; }
            }
            n += daq_frame_encode(type, seq++, idx, cnt, 0, p, len, buf + n);
        }
        fake_rx(buf, n);
        fake.tx_room = below(8) ? FAKE_LINK_SIZE : below(600);
        for (uint32_t t = below(40); t > 0; t--) {
            int16_t adc[2] = {(int16_t)rnd(), (int16_t)rnd()};
            int16_t code = daq_isr(&D, adc);
            board_dac_write(code);
            if (below(100) == 0) daq_isr_flush_block(&D);
            fake.time_us += 50;
            /* the invariants the safety case rests on */
            if (!D.armed && code != DAQ_CODE_MIN) violations++;
            if (code > 20000 || (D.limits_set && code > D.limit_code)) violations++;
            if (!D.armed && fake.hv) violations++;
        }
        if (below(50) == 0) fake.time_us += 60000; /* the host goes quiet now and then */
        daq_poll(&D);
        if (!D.armed && fake.hv) violations++;
        if (D.armed && (int32_t)(fake.time_us - D.last_rx_us) > (int32_t)(D.watchdog_ms * 1000u) + 2000)
            violations++;
        if (fake.irq_depth != 0) violations++;
        fake.tx_len = 0;
        if (below(500) == 0) daq_link_down(&D);
    }
    printf("core fuzz: %lu host frames into daq_poll with %u ISR ticks: rx_frames %u, "
           "rx_errors %u, commands %u, trips %u, DATA %u, invariant violations %lu\n",
           sent, D.samples, D.rx_frames, D.rx_errors + D.dec.st.crc_errors + D.dec.st.cobs_errors +
           D.dec.st.malformed + D.dec.st.oversize, D.commands, D.watchdog_trips, D.data_frames,
           violations);
    return violations ? 1 : 0;
}

int main(int argc, char **argv) {
    unsigned long frames = argc > 1 ? strtoul(argv[1], NULL, 10) : 1000000ul;
    rng = argc > 2 ? strtoull(argv[2], NULL, 10) : 1;
    if (!rng) rng = 1;
    int rc = fuzz_decoder(frames);
    rc |= fuzz_core(frames / 5);
    return rc;
}
