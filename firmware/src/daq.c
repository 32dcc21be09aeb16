/* The DAQ firmware core (daq.h, docs/daq-protocol.md). */
#include "daqfw/daq.h"

#include <string.h>

#include "daqfw/board.h"

#define BLK_MASK (DAQ_BLOCK_RING - 1u)
#define OUT_MASK (DAQ_OUT_RING - 1u)
#define EVENT_FLAGS (DAQ_F_OUTPUT_LATE | DAQ_F_OUTPUT_CLAMPED)

static bool idx_le(uint32_t a, uint32_t b) { return !daq_idx_before(b, a); } /* a <= b */

static uint16_t state_flags(const daq_t *d) {
    uint16_t f = 0;
    if (d->armed) f |= DAQ_F_ARMED;
    if (d->streaming) f |= DAQ_F_STREAMING;
    if (d->tripped) f |= DAQ_F_WATCHDOG_TRIPPED;
    if (d->limits_set) f |= DAQ_F_LIMITS_SET;
    if (d->faulted) f |= DAQ_F_FAULT;
    return f;
}

/* ---------------------------------------------------------------- actions on shared state */
/* Callers hold the critical section (or are the ISR). */
static void disarm_locked(daq_t *d) {
    d->armed = false;
    board_hv_enable(false);
    d->dac_code = d->id.dac_zero_code;
    board_dac_write(d->id.dac_zero_code);
}

static void trip_locked(daq_t *d) {
    disarm_locked(d);
    d->tripped = true;
    d->trip_idx = d->counter;
    d->watchdog_trips = d->watchdog_trips + 1u;
    d->status_requests = d->status_requests + 1u;
}

void daq_watchdog_trip(daq_t *d) {
    uint32_t s = board_irq_save();
    trip_locked(d);
    board_irq_restore(s);
}

void daq_fault(daq_t *d) {
    uint32_t s = board_irq_save();
    disarm_locked(d);
    d->faulted = true;
    d->faults = d->faults + 1u;
    d->status_requests = d->status_requests + 1u;
    board_irq_restore(s);
}

/* No valid host frame for watchdog_ms while armed.  Signed difference: a clock read a little
 * before the last reception (the emulator's ticks) is not a huge silence. */
static bool watchdog_expired(const daq_t *d, uint32_t now) {
    return (int32_t)(now - d->last_rx_us) > (int32_t)((uint32_t)d->watchdog_ms * 1000u);
}

/* ---------------------------------------------------------------- transmit */
static void tx_flush(daq_t *d) {
    if (!d->tx_len) return;
    size_t k = board_link_write(d->tx, d->tx_len);
    if (k > d->tx_len) k = d->tx_len;
    if (k) {
        memmove(d->tx, d->tx + k, d->tx_len - k);
        d->tx_len -= (uint32_t)k;
    }
}

/* Frame the payload already at scratch + header and stage it; false (and the sequence number
 * used up: the host sees a lost frame) when it does not fit with `reserve` bytes to spare. */
static bool send_frame(daq_t *d, uint8_t type, uint32_t idx, uint16_t n, uint16_t flags,
                       size_t len, uint32_t reserve) {
    size_t need = DAQ_COBS_MAX(DAQ_HEADER_SIZE + len + DAQ_CRC_SIZE) + 1u;
    uint16_t seq = d->tx_seq++;
    if (DAQ_TX_BUF - d->tx_len < need + reserve) {
        tx_flush(d);
        if (DAQ_TX_BUF - d->tx_len < need + reserve) return false;
    }
    size_t r = daq_frame_raw(type, seq, idx, n, flags, d->scratch + DAQ_HEADER_SIZE, len,
                             d->scratch);
    d->tx_len += (uint32_t)daq_frame_wrap(d->scratch, r, d->tx + d->tx_len);
    return true;
}

static void send_control(daq_t *d, uint8_t type, size_t len) {
    if (!send_frame(d, type, d->counter, 0, state_flags(d), len, 0)) d->main_overruns++;
}

static uint32_t rx_errors_total(const daq_t *d) {
    const daq_decoder_stats_t *st = &d->dec.st;
    return d->rx_errors + st->crc_errors + st->cobs_errors + st->malformed + st->oversize;
}

static void send_status(daq_t *d, uint32_t now) {
    uint8_t *p = d->scratch + DAQ_HEADER_SIZE;
    daq_put_u16(p, (uint16_t)d->watchdog_trips);
    daq_put_u16(p + 2, 0);
    daq_put_u32(p + 4, d->rx_frames);
    daq_put_u32(p + 8, rx_errors_total(d));
    daq_put_u32(p + 12, d->isr_late + d->main_late);
    daq_put_u32(p + 16, d->clamped);
    daq_put_u32(p + 20, d->isr_overruns + d->main_overruns);
    daq_put_i16(p + 24, d->dac_code);
    daq_put_i16(p + 26, d->limits_set ? d->limit_code : d->id.dac_zero_code);
    daq_put_u16(p + 28, d->watchdog_ms);
    daq_put_u16(p + 30, d->output_delay);
    send_control(d, DAQ_T_STATUS, DAQ_STATUS_SIZE);
    d->next_status_us = now + DAQ_STATUS_PERIOD_US;
}

static void send_id(daq_t *d) {
    const daq_identity_t *id = &d->id;
    uint8_t *p = d->scratch + DAQ_HEADER_SIZE;
    p[0] = DAQ_PROTOCOL_VERSION;
    p[1] = id->n_channels;
    p[2] = DAQ_FW_MAJOR;
    p[3] = DAQ_FW_MINOR;
    daq_put_u32(p + 4, id->sample_rate_hz);
    daq_put_u16(p + 8, id->max_block);
    daq_put_u16(p + 10, id->max_output_delay);
    daq_put_u32(p + 12, id->serial);
    daq_put_f32(p + 16, id->dac_lo_v);
    daq_put_f32(p + 20, id->dac_hi_v);
    daq_put_i16(p + 24, id->dac_abs_max_code);
    daq_put_u16(p + 26, id->caps);
    memcpy(p + 28, id->name, sizeof id->name);
    for (unsigned c = 0; c < id->n_channels; c++) {
        daq_put_f32(p + DAQ_ID_HEAD_SIZE + DAQ_ID_CHANNEL_SIZE * c, id->ch_lo_v[c]);
        daq_put_f32(p + DAQ_ID_HEAD_SIZE + DAQ_ID_CHANNEL_SIZE * c + 4, id->ch_hi_v[c]);
    }
    send_control(d, DAQ_T_ID, DAQ_ID_HEAD_SIZE + DAQ_ID_CHANNEL_SIZE * id->n_channels);
}

static void send_ack(daq_t *d, uint16_t req, uint8_t op, int8_t res) {
    uint8_t *p = d->scratch + DAQ_HEADER_SIZE;
    daq_put_u16(p, req);
    p[2] = op;
    p[3] = (uint8_t)res;
    send_control(d, DAQ_T_ACK, DAQ_ACK_SIZE);
}

/* DATA frames of the blocks the ISR finished, in order. */
static void drain_blocks(daq_t *d) {
    while (d->blk_tail != d->blk_head) {
        const daq_block_t *b = &d->blocks[d->blk_tail & BLK_MASK];
        uint8_t *p = d->scratch + DAQ_HEADER_SIZE;
        bool echo = (b->flags & DAQ_F_ECHO_VALID) != 0;
        p[0] = b->channels;
        p[1] = 0;
        daq_put_u32(p + 2, echo ? b->echo_tag : 0u);
        daq_put_u32(p + 6, echo ? b->echo_idx : 0u);
        daq_put_i16(p + 10, b->out_code);
        size_t m = (size_t)b->n * b->channels;
        for (size_t i = 0; i < m; i++) daq_put_i16(p + DAQ_DATA_HEAD_SIZE + 2 * i, b->codes[i]);
        uint16_t flags = (uint16_t)(state_flags(d) | b->flags | d->main_carry);
        if (send_frame(d, DAQ_T_DATA, b->first, b->n, flags, DAQ_DATA_HEAD_SIZE + 2 * m,
                       DAQ_TX_CTRL_RESERVE)) {
            d->data_frames++;
            d->main_carry = 0;
        } else { /* the link does not keep up: this frame is lost, the next one says so */
            d->main_overruns++;
            d->main_carry |= (uint16_t)(DAQ_F_TX_OVERRUN | (b->flags & EVENT_FLAGS));
        }
        board_barrier();
        d->blk_tail = d->blk_tail + 1u;
    }
}

/* ---------------------------------------------------------------- host frames */
static int8_t cmd_configure(daq_t *d, const uint8_t *a, size_t len) {
    if (len != DAQ_CONFIGURE_ARGS_SIZE) return DAQ_R_BAD_ARGS;
    if (d->streaming) return DAQ_R_BAD_STATE;
    uint16_t block = daq_get_u16(a), wd = daq_get_u16(a + 2), delay = daq_get_u16(a + 4);
    uint8_t ch = a[6];
    if (block < 1 || block > d->id.max_block || wd < 1 || wd > DAQ_WATCHDOG_MAX_MS ||
        delay > d->id.max_output_delay || ch < 1 || ch > d->id.n_channels)
        return DAQ_R_BAD_ARGS;
    uint32_t s = board_irq_save();
    d->block_samples = block;
    d->watchdog_ms = wd;
    d->req_delay = delay;
    d->output_delay = delay > d->id.min_output_delay ? delay : d->id.min_output_delay;
    d->channels = ch;
    board_irq_restore(s);
    return DAQ_R_OK;
}

static int8_t cmd_set_limits(daq_t *d, const uint8_t *a, size_t len) {
    if (len != DAQ_LIMITS_ARGS_SIZE) return DAQ_R_BAD_ARGS;
    int16_t code = daq_get_i16(a);
    if (code > d->id.dac_abs_max_code) return DAQ_R_ABOVE_LIMIT;
    if (code < d->id.dac_zero_code) return DAQ_R_BAD_ARGS;
    uint32_t s = board_irq_save();
    d->limit_code = code;
    d->limits_set = true;
    if (d->dac_code > code) {
        d->dac_code = code;
        board_dac_write(code);
    }
    board_irq_restore(s);
    return DAQ_R_OK;
}

static int8_t cmd_arm(daq_t *d) {
    if (!d->limits_set || d->faulted) return DAQ_R_BAD_STATE;
    uint32_t s = board_irq_save();
    d->tripped = false;
    if (!d->armed) { /* the DAC stays at the 0 V code until the next output is applied */
        d->armed = true;
        board_hv_enable(true);
    }
    board_irq_restore(s);
    return DAQ_R_OK;
}

static void cmd_start(daq_t *d) {
    if (d->streaming) return;
    uint32_t s = board_irq_save();
    uint32_t k = d->counter;
    d->stream_first = k;
    d->host_progress = k - 1u;
    d->out_tail = d->out_head; /* forget queued outputs (the ISR is masked) */
    d->applied_tag = k - 1u;   /* ... and the echo: tags before the stream are stale */
    d->last_queued = k - 1u;
    d->echo_valid = false;
    d->blk_n = 0;
    d->blk_drop = false;
    d->isr_flags = 0;
    d->streaming = true;
    board_irq_restore(s);
}

static void cmd_stop(daq_t *d) {
    uint32_t s = board_irq_save();
    d->streaming = false;
    d->blk_n = 0; /* the partial block is dropped */
    d->blk_drop = false;
    board_irq_restore(s);
}

static void handle_cmd(daq_t *d, const daq_frame_t *f, uint32_t now) {
    uint16_t req = daq_get_u16(f->payload);
    uint8_t op = f->payload[2];
    const uint8_t *args = f->payload + DAQ_CMD_HEAD_SIZE;
    size_t alen = (size_t)f->len - DAQ_CMD_HEAD_SIZE;
    int8_t res = DAQ_R_OK;
    d->commands++;
    switch (op) {
    case DAQ_OP_IDENTIFY: send_id(d); break;
    case DAQ_OP_CONFIGURE: res = cmd_configure(d, args, alen); break;
    case DAQ_OP_SET_LIMITS: res = cmd_set_limits(d, args, alen); break;
    case DAQ_OP_ARM: res = cmd_arm(d); break;
    case DAQ_OP_DISARM: {
        uint32_t s = board_irq_save();
        disarm_locked(d);
        board_irq_restore(s);
        break;
    }
    case DAQ_OP_START: cmd_start(d); break;
    case DAQ_OP_STOP: cmd_stop(d); break;
    case DAQ_OP_GET_STATUS: send_status(d, now); break;
    default: res = DAQ_R_UNKNOWN_OPCODE; break;
    }
    send_ack(d, req, op, res);
    if ((op == DAQ_OP_ARM || op == DAQ_OP_DISARM) && res == DAQ_R_OK) send_status(d, now);
}

static void progress_to(daq_t *d, uint32_t idx) {
    if (daq_idx_before(d->host_progress, idx)) d->host_progress = idx;
}

static void handle_output(daq_t *d, const daq_frame_t *f) {
    if (f->len != 2u * f->n) {
        d->rx_errors++;
        return;
    }
    d->outputs_received += f->n;
    if (!d->streaming) return; /* START forgets them anyway */
    for (uint16_t i = 0; i < f->n; i++) {
        uint32_t tag = f->idx + i;
        uint32_t head = d->out_head;
        /* the queue stays in tag order (the ISR's search relies on it): a tag not newer than
         * the last queued one (so than the last applied), or no room, is late */
        if (idx_le(tag, d->last_queued) || head - d->out_tail >= DAQ_OUT_RING) {
            d->main_late++;
            d->main_carry |= DAQ_F_OUTPUT_LATE;
            continue;
        }
        daq_output_t *o = &d->outs[head & OUT_MASK];
        o->tag = tag;
        o->code = daq_get_i16(f->payload + 2u * i);
        board_barrier();
        d->out_head = head + 1u;
        d->last_queued = tag;
    }
    if (f->n) progress_to(d, f->idx + f->n - 1u);
}

static void handle_frame(daq_t *d, const daq_frame_t *f, uint32_t now) {
    d->rx_frames++;
    d->last_rx_us = now; /* any valid host frame feeds the watchdog */
    switch (f->type) {
    case DAQ_T_OUTPUT: handle_output(d, f); break;
    case DAQ_T_HEARTBEAT:
        if (f->idx != DAQ_NO_INDEX) progress_to(d, f->idx);
        break;
    case DAQ_T_CMD:
        if (f->len < DAQ_CMD_HEAD_SIZE)
            d->rx_errors++;
        else
            handle_cmd(d, f, now);
        break;
    default: d->rx_errors++; break; /* not a host frame type: ignored and counted */
    }
}

/* ---------------------------------------------------------------- main loop */
void daq_init(daq_t *d, const daq_identity_t *id) {
    memset(d, 0, sizeof *d);
    d->id = *id;
    if (d->id.n_channels > DAQ_MAX_CHANNELS) d->id.n_channels = DAQ_MAX_CHANNELS;
    if (d->id.max_block > DAQ_MAX_BLOCK) d->id.max_block = DAQ_MAX_BLOCK;
    if (d->id.max_output_delay > DAQ_OUT_RING / 2u) d->id.max_output_delay = DAQ_OUT_RING / 2u;
    if (d->id.min_output_delay > d->id.max_output_delay)
        d->id.min_output_delay = d->id.max_output_delay;
    d->block_samples = d->id.max_block < 20u ? d->id.max_block : 20u;
    d->watchdog_ms = d->id.default_watchdog_ms;
    d->output_delay = d->id.min_output_delay;
    d->channels = d->id.n_channels;
    d->limit_code = d->id.dac_zero_code;
    d->applied_tag = DAQ_NO_INDEX;
    d->host_progress = DAQ_NO_INDEX;
    daq_decoder_init(&d->dec);
    disarm_locked(d); /* the ISR is not running yet */
    uint32_t now = board_time_us();
    d->last_rx_us = now;
    d->next_status_us = now;
    d->next_heartbeat_us = now;
    d->tx[0] = 0; /* so that a boot banner or line noise cannot swallow the first frame */
    d->tx_len = 1;
}

void daq_poll(daq_t *d) {
    uint32_t now = board_time_us();
    tx_flush(d);
    drain_blocks(d); /* before the ACKs of what the host sends now */
    for (;;) {
        size_t n = board_link_read(d->rxbuf, sizeof d->rxbuf);
        if (!n) break;
        const uint8_t *p = d->rxbuf;
        while (n) {
            daq_frame_t f;
            bool got;
            size_t used = daq_decoder_feed(&d->dec, p, n, &f, &got);
            p += used;
            n -= used;
            if (got) handle_frame(d, &f, now);
        }
    }
    if (d->armed && watchdog_expired(d, now)) {
        uint32_t s = board_irq_save();
        if (d->armed) trip_locked(d);
        board_irq_restore(s);
    }
    uint32_t req = d->status_requests;
    if (req != d->status_done) { /* a trip or a fault: STATUS at once */
        d->status_done = req;
        send_status(d, now);
    }
    if (d->streaming) {
        if (!daq_idx_before(now, d->next_status_us)) send_status(d, now);
        d->next_heartbeat_us = now;
    } else {
        if (!daq_idx_before(now, d->next_heartbeat_us)) {
            send_control(d, DAQ_T_HEARTBEAT, 0);
            d->next_heartbeat_us = now + DAQ_HEARTBEAT_PERIOD_US;
        }
        d->next_status_us = now;
    }
    tx_flush(d);
}

uint32_t daq_poll_due_us(const daq_t *d, uint32_t now) {
    if (d->status_requests != d->status_done || d->blk_tail != d->blk_head) return 0;
    int32_t due = d->tx_len ? 1000 : (int32_t)DAQ_HEARTBEAT_PERIOD_US;
    int32_t t = (int32_t)((d->streaming ? d->next_status_us : d->next_heartbeat_us) - now);
    if (t < due) due = t;
    if (d->armed) {
        t = (int32_t)(d->last_rx_us + (uint32_t)d->watchdog_ms * 1000u + 1u - now);
        if (t < due) due = t;
    }
    return due > 0 ? (uint32_t)due : 0u;
}

void daq_link_down(daq_t *d) {
    uint32_t s = board_irq_save();
    disarm_locked(d);
    d->streaming = false;
    d->blk_n = 0;
    d->blk_drop = false;
    board_irq_restore(s);
    d->blk_tail = d->blk_head; /* blocks not yet framed are for a host that is gone */
    daq_decoder_reset(&d->dec);
    d->tx[0] = 0;
    d->tx_len = 1;
}

/* ---------------------------------------------------------------- the sample ISR */
static void commit_block(daq_t *d) {
    if (d->blk_drop) { /* the ring was full: the host sees a gap in idx and TX_OVERRUN */
        d->isr_overruns = d->isr_overruns + 1u;
        d->isr_carry |= DAQ_F_TX_OVERRUN;
        d->isr_flags &= (uint16_t)EVENT_FLAGS;
    } else {
        uint32_t head = d->blk_head;
        daq_block_t *b = &d->blocks[head & BLK_MASK];
        b->n = d->blk_n;
        b->channels = d->channels;
        b->flags = (uint16_t)(d->isr_flags | d->isr_carry |
                              (d->echo_valid ? DAQ_F_ECHO_VALID : 0u));
        b->echo_tag = d->applied_tag;
        b->echo_idx = d->applied_idx;
        b->out_code = d->dac_code;
        board_barrier();
        d->blk_head = head + 1u;
        d->isr_flags = 0;
        d->isr_carry = 0;
    }
    d->blk_n = 0;
}

bool daq_isr_sample(daq_t *d, const int16_t *adc) {
    uint32_t s = d->counter;
    bool done = false;
    d->samples = d->samples + 1u;
    if (d->streaming) {
        uint8_t ch = d->channels;
        if (d->blk_n == 0) d->blk_drop = d->blk_head - d->blk_tail >= DAQ_BLOCK_RING;
        if (!d->blk_drop) {
            daq_block_t *b = &d->blocks[d->blk_head & BLK_MASK];
            if (d->blk_n == 0) b->first = s;
            memcpy(&b->codes[(size_t)d->blk_n * ch], adc, (size_t)ch * sizeof adc[0]);
        }
        if (adc[0] == DAQ_CODE_MAX || adc[0] == DAQ_CODE_MIN) d->isr_flags |= DAQ_F_ADC_SATURATED;
        if (++d->blk_n >= d->block_samples) {
            done = !d->blk_drop;
            commit_block(d);
        }
    }
    d->counter = s + 1u;
    return done;
}

void daq_isr_flush_block(daq_t *d) {
    if (d->streaming && d->blk_n) commit_block(d);
}

int16_t daq_isr_output(daq_t *d) {
    uint32_t s = d->counter - 1u; /* the slot [s, s+1) of the latest sample */
    if (d->streaming && !daq_idx_before(s, d->stream_first)) {
        uint32_t delay = d->output_delay, tail = d->out_tail, head = d->out_head;
        /* The queue is in tag order, so the due outputs are a prefix of it: find its length
         * by bisection (a bounded ISR however many arrived late at once). */
        uint32_t lo = 0, hi = head - tail;
        while (lo < hi) {
            uint32_t mid = lo + (hi - lo + 1u) / 2u;
            if (daq_idx_before(s, d->outs[(tail + mid - 1u) & OUT_MASK].tag + delay))
                hi = mid - 1u; /* the mid-th is not due yet */
            else
                lo = mid;
        }
        daq_output_t cand = {0, 0};
        bool have = lo > 0;
        if (have) {
            cand = d->outs[(tail + lo - 1u) & OUT_MASK]; /* the newest due */
            if (lo > 1u) { /* the older due ones are superseded */
                d->isr_late = d->isr_late + (lo - 1u);
                d->isr_flags |= DAQ_F_OUTPUT_LATE;
            }
            board_barrier();
            d->out_tail = tail + lo;
        }
        if (have) {
            if (daq_idx_before(cand.tag + delay, s)) { /* it missed its slot: applied now */
                d->isr_late = d->isr_late + 1u;
                d->isr_flags |= DAQ_F_OUTPUT_LATE;
            }
            int16_t code = cand.code, zero = d->id.dac_zero_code;
            int16_t limit = d->limits_set ? d->limit_code : zero;
            if (code > limit) {
                code = limit;
                d->clamped = d->clamped + 1u;
                d->isr_flags |= DAQ_F_OUTPUT_CLAMPED;
            } else if (code < zero) {
                code = zero;
            }
            if (d->armed) d->dac_code = code;
            d->applied_tag = cand.tag;
            d->applied_idx = s;
            d->echo_valid = true;
            d->applied = d->applied + 1u;
        }
    }
    if (d->armed && watchdog_expired(d, board_time_us())) trip_locked(d);
    return d->dac_code;
}

int16_t daq_isr(daq_t *d, const int16_t *adc) {
    daq_isr_sample(d, adc);
    return daq_isr_output(d);
}

bool daq_host_answered(const daq_t *d, uint32_t *need) {
    uint32_t n = d->counter - 1u - d->output_delay;
    *need = n;
    return daq_idx_before(n, d->stream_first) || idx_le(n, d->host_progress);
}

/* ---------------------------------------------------------------- inspection */
void daq_snapshot(const daq_t *d, daq_snapshot_t *s) {
    memset(s, 0, sizeof *s);
    s->counter = d->counter;
    s->flags = state_flags(d);
    s->dac_code = d->dac_code;
    s->limit_code = d->limits_set ? d->limit_code : d->id.dac_zero_code;
    s->zero_code = d->id.dac_zero_code;
    s->block_samples = d->block_samples;
    s->watchdog_ms = d->watchdog_ms;
    s->output_delay = d->output_delay;
    s->channels = d->channels;
    s->stream_first = d->stream_first;
    s->host_progress = d->host_progress;
    s->trip_idx = d->trip_idx;
    s->echo_valid = d->echo_valid;
    s->applied_tag = d->applied_tag;
    s->applied_idx = d->applied_idx;
    s->rx_frames = d->rx_frames;
    s->rx_errors = rx_errors_total(d);
    s->late_outputs = d->isr_late + d->main_late;
    s->clamped_outputs = d->clamped;
    s->tx_overruns = d->isr_overruns + d->main_overruns;
    s->watchdog_trips = d->watchdog_trips;
    s->outputs_received = d->outputs_received;
    s->outputs_applied = d->applied;
    s->commands = d->commands;
    s->data_frames = d->data_frames;
    s->samples = d->samples;
    s->faults = d->faults;
    s->tx_pending = d->tx_len;
    s->decoder = d->dec.st;
}
