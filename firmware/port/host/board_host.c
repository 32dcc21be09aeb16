/* The host port: the firmware core as a shared library for the emulator (drivers/emulator.py,
 * loaded with ctypes) and the Python tests.
 *
 * Each host_t is the board of one emulated DAQ: the "ADC" codes come from the caller (the
 * simulated rig), the DAC code and the HV-enable line are recorded in host_board for the
 * caller to put on the simulated amplifier, the link is two byte FIFOs the caller fills from
 * and drains to its pty, and the time is what the caller last wrote to host_board.time_us (the
 * emulator uses wall time, tests their own clock).  The caller runs the "ISR" (host_sample,
 * host_output) and the main loop (host_poll) from one thread, so the critical section only
 * counts its nesting (tests check that it is balanced).  Every entry point takes the instance
 * and makes it current for the board_* functions of the calling thread. */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "daqfw/board.h"
#include "daqfw/daq.h"

#define HOST_RX_SIZE (64u * 1024u)
/* The emulated board's USB TX FIFO: a few kilobytes, as the endpoint buffers of a device
 * stack (full -> the core drops DATA frames: TX_OVERRUN).  Beyond it only the pty's own
 * buffer holds data, as the host's tty buffer does behind a USB CDC port. */
#define HOST_TX_SIZE (16u * 1024u)

struct host_board { /* read and written by the caller (ctypes): keep in step with emulator.py */
    int32_t dac_code;
    int32_t hv_on;
    uint32_t dac_writes;
    uint32_t hv_writes;
    uint32_t time_us;
    int32_t irq_depth;
    int32_t irq_max_depth;
    int32_t irq_unbalanced;
};

typedef struct {
    struct host_board board; /* first: the caller maps it at the instance's address */
    size_t rx_head, rx_tail, tx_head, tx_tail; /* free-running byte counts */
    uint8_t rx[HOST_RX_SIZE];
    uint8_t tx[HOST_TX_SIZE];
    daq_t daq;
} host_t;

static _Thread_local host_t *cur;

/* ---------------------------------------------------------------- board interface */
void board_adc_sample(int16_t *codes) { (void)codes; /* the caller passes the codes */ }

void board_dac_write(int16_t code) {
    cur->board.dac_code = code;
    cur->board.dac_writes++;
}

void board_hv_enable(bool on) {
    cur->board.hv_on = on;
    cur->board.hv_writes++;
}

size_t board_link_read(uint8_t *buf, size_t max) {
    host_t *h = cur;
    size_t n = 0;
    while (n < max && h->rx_tail != h->rx_head) buf[n++] = h->rx[h->rx_tail++ % HOST_RX_SIZE];
    return n;
}

size_t board_link_write(const uint8_t *buf, size_t n) {
    host_t *h = cur;
    size_t room = HOST_TX_SIZE - (h->tx_head - h->tx_tail), k = n < room ? n : room;
    for (size_t i = 0; i < k; i++) h->tx[h->tx_head++ % HOST_TX_SIZE] = buf[i];
    return k;
}

uint32_t board_time_us(void) { return cur->board.time_us; }

uint32_t board_irq_save(void) {
    struct host_board *b = &cur->board;
    int32_t prev = b->irq_depth++;
    if (b->irq_depth > b->irq_max_depth) b->irq_max_depth = b->irq_depth;
    return (uint32_t)prev;
}

void board_irq_restore(uint32_t state) {
    struct host_board *b = &cur->board;
    if ((int32_t)state != b->irq_depth - 1) b->irq_unbalanced++;
    b->irq_depth = (int32_t)state;
}

void board_barrier(void) { __atomic_thread_fence(__ATOMIC_SEQ_CST); }

/* ---------------------------------------------------------------- what the caller calls */
size_t host_size(void) { return sizeof(host_t); }
size_t host_identity_size(void) { return sizeof(daq_identity_t); }
size_t host_snapshot_size(void) { return sizeof(daq_snapshot_t); }
size_t host_decoder_size(void) { return sizeof(daq_decoder_t); }

void host_init(host_t *h, const daq_identity_t *id, uint32_t time_us) {
    memset(h, 0, sizeof *h);
    cur = h;
    h->board.time_us = time_us;
    daq_init(&h->daq, id);
}

/* The port's timer ISR, split for a host-paced emulator: latch the sample (returns 1 when it
 * completed a block), then choose and write the output (returns the code). */
int host_sample(host_t *h, int c0, int c1) {
    int16_t adc[DAQ_MAX_CHANNELS] = {(int16_t)c0, (int16_t)c1};
    cur = h;
    return daq_isr_sample(&h->daq, adc);
}

int host_output(host_t *h) {
    cur = h;
    int16_t code = daq_isr_output(&h->daq);
    board_dac_write(code);
    return code;
}

void host_flush_block(host_t *h) {
    cur = h;
    daq_isr_flush_block(&h->daq);
}

void host_poll(host_t *h) {
    cur = h;
    daq_poll(&h->daq);
}

uint32_t host_poll_due_us(host_t *h) { return daq_poll_due_us(&h->daq, h->board.time_us); }

int host_answered(host_t *h, uint32_t *need) { return daq_host_answered(&h->daq, need); }

/* The state bits of the device flags (ARMED, STREAMING, ...). */
uint32_t host_flags(host_t *h) {
    const daq_t *d = &h->daq;
    return (d->armed ? DAQ_F_ARMED : 0u) | (d->streaming ? DAQ_F_STREAMING : 0u) |
           (d->tripped ? DAQ_F_WATCHDOG_TRIPPED : 0u) | (d->limits_set ? DAQ_F_LIMITS_SET : 0u) |
           (d->faulted ? DAQ_F_FAULT : 0u);
}

/* Samples until the block being filled is complete (0 when not streaming). */
uint32_t host_block_remaining(host_t *h) {
    const daq_t *d = &h->daq;
    return d->streaming ? (uint32_t)(d->block_samples - d->blk_n) : 0u;
}

void host_link_down(host_t *h) {
    cur = h;
    daq_link_down(&h->daq);
}

void host_watchdog_trip(host_t *h) {
    cur = h;
    daq_watchdog_trip(&h->daq);
}

void host_snapshot(host_t *h, daq_snapshot_t *s) { daq_snapshot(&h->daq, s); }

/* Bytes from the host into the link (returns how many fitted). */
size_t host_link_put(host_t *h, const uint8_t *p, size_t n) {
    size_t room = HOST_RX_SIZE - (h->rx_head - h->rx_tail), k = n < room ? n : room;
    for (size_t i = 0; i < k; i++) h->rx[h->rx_head++ % HOST_RX_SIZE] = p[i];
    return k;
}

/* Bytes for the host, at most max, without taking them (host_link_drop takes them). */
size_t host_link_peek(host_t *h, uint8_t *p, size_t max) {
    size_t n = 0;
    for (size_t t = h->tx_tail; n < max && t != h->tx_head; t++) p[n++] = h->tx[t % HOST_TX_SIZE];
    return n;
}

void host_link_drop(host_t *h, size_t n) {
    size_t have = h->tx_head - h->tx_tail;
    h->tx_tail += n < have ? n : have;
}

/* The cable is gone: both FIFOs are emptied. */
void host_link_clear(host_t *h) { h->rx_head = h->rx_tail = h->tx_head = h->tx_tail = 0; }
