/* The sample ISR's cost on the host build, for valgrind --tool=callgrind (make isr-cost):
 * each scenario calls daq_isr through its own wrapper, so that callgrind's inclusive count of
 * the wrapper divided by its calls is the instructions of one ISR in that scenario.
 *   idle     not streaming: the counter only
 *   typical  streaming and armed, blocks of 4, one output due per tick (D = 8)
 *   commit   the tick that completes a block of 100 samples
 *   worst    armed, 255 queued outputs all due at once (the supersede loop at its longest),
 *            a block completed, Vout on a rail, the watchdog checked */
#include <stdio.h>
#include <string.h>

#include "daqfw/board.h"
#include "daqfw/daq.h"
#include "fake_board.h"

#define NOINLINE __attribute__((noinline))

static daq_t D;
static int16_t adc[2] = {100, -100};
static volatile int16_t sink;

NOINLINE void isr_idle(void) { sink = daq_isr(&D, adc); }
NOINLINE void isr_typical(void) { sink = daq_isr(&D, adc); }
NOINLINE void isr_commit(void) { sink = daq_isr(&D, adc); }
NOINLINE void isr_worst(void) { sink = daq_isr(&D, adc); }

static void boot(uint16_t block, uint16_t delay) {
    fake_reset();
    daq_identity_t id = fake_identity();
    daq_init(&D, &id);
    /* configured, limits set, armed and streaming, as after the host's handshake */
    D.block_samples = block;
    D.output_delay = delay;
    D.watchdog_ms = 50;
    D.limit_code = 20000;
    D.limits_set = true;
}

static void start(void) {
    D.stream_first = D.counter;
    D.applied_tag = D.counter - 1u;
    D.streaming = true;
    D.armed = true;
}

static void push(uint32_t tag, int16_t code) {
    D.outs[D.out_head % DAQ_OUT_RING] = (daq_output_t){tag, code};
    D.out_head++;
}

int main(void) {
    boot(4, 8);
    for (int i = 0; i < 10000; i++) isr_idle();
    start();
    for (int i = 0; i < 10000; i++) { /* the host answers every sample in time */
        push(D.counter, (int16_t)(i & 0x3FFF));
        isr_typical();
        D.blk_tail = D.blk_head; /* the main loop keeps up */
        fake.time_us += 50;
        D.last_rx_us = fake.time_us;
    }
    boot(100, 0);
    start();
    for (int r = 0; r < 200; r++) {
        for (int i = 0; i < 99; i++) daq_isr(&D, adc);
        isr_commit();
        D.blk_tail = D.blk_head;
    }
    for (int r = 0; r < 200; r++) {
        boot(4, 0);
        start();
        for (int i = 0; i < 3; i++) daq_isr(&D, adc);
        for (int i = 0; i < 255; i++) push(D.counter - 3u + (uint32_t)i % 3u, 30000);
        /* tags are due and increasing: make them so */
        for (int i = 0; i < 255; i++) D.outs[i].tag = D.stream_first + (uint32_t)(i * 3 / 255);
        adc[0] = DAQ_CODE_MAX;
        isr_worst();
        adc[0] = 100;
    }
    printf("isr_cost: done\n");
    return 0;
}
