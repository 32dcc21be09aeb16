/* The DAQ firmware core: docs/daq-protocol.md, one implementation for every board and for the
 * emulator (drivers/emulator.py loads the host build with ctypes).
 *
 * Contexts.  daq_isr (or its two halves daq_isr_sample / daq_isr_output) runs in the sample
 * ISR, once per tick of the 20 kHz timer; everything else runs in the main loop (daq_poll as
 * often as it can, at least once per block).  They hand data over through two
 * single-producer/single-consumer rings: blocks of samples (ISR -> main) and tagged outputs
 * (main -> ISR).  State both sides write (arming, streaming, limits) changes inside
 * board_irq_save/restore; counters have one writer each.
 *
 * No heap, no stdio; the state is one daq_t the port allocates statically. */
#ifndef DAQFW_DAQ_H
#define DAQFW_DAQ_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "daqfw/proto.h"

#define DAQ_FW_MAJOR 1u
#define DAQ_FW_MINOR 0u
#define DAQ_MAX_CHANNELS 2u
#define DAQ_MAX_BLOCK 100u       /* samples per DATA frame, at most (ID max block) */
#define DAQ_BLOCK_RING 16u       /* blocks the ISR can hand over before the main loop drains */
#define DAQ_OUT_RING 256u        /* queued outputs (>= max delay + a block or two) */
#define DAQ_TX_BUF 2048u         /* encoded frames staged for board_link_write */
#define DAQ_TX_CTRL_RESERVE 256u /* DATA frames leave this much room for ACK/STATUS/ID */
#define DAQ_STATUS_PERIOD_US 250000u
#define DAQ_HEARTBEAT_PERIOD_US 100000u
#define DAQ_WATCHDOG_MAX_MS 10000u

_Static_assert((DAQ_BLOCK_RING & (DAQ_BLOCK_RING - 1u)) == 0, "ring sizes are powers of 2");
_Static_assert((DAQ_OUT_RING & (DAQ_OUT_RING - 1u)) == 0, "ring sizes are powers of 2");
_Static_assert(DAQ_DATA_HEAD_SIZE + 2u * DAQ_MAX_BLOCK * DAQ_MAX_CHANNELS <= DAQ_MAX_PAYLOAD,
               "a full block fits one DATA frame");

/* What the board is: the ID frame and the limits of this build. */
typedef struct {
    uint32_t sample_rate_hz;
    uint32_t serial;
    uint16_t max_block;           /* <= DAQ_MAX_BLOCK */
    uint16_t max_output_delay;    /* <= DAQ_OUT_RING / 2 */
    uint16_t min_output_delay;    /* the board's own delay: applied D = max(this, requested) */
    uint16_t default_watchdog_ms; /* before CONFIGURE */
    uint16_t caps;                /* DAQ_CAP_* */
    int16_t dac_zero_code;        /* the code of 0 V at the amplifier input */
    int16_t dac_abs_max_code;     /* the hardware ceiling of the amplifier input */
    uint8_t n_channels;           /* <= DAQ_MAX_CHANNELS */
    float dac_lo_v, dac_hi_v;
    float ch_lo_v[DAQ_MAX_CHANNELS], ch_hi_v[DAQ_MAX_CHANNELS];
    char name[16]; /* ASCII, zero padded */
} daq_identity_t;

typedef struct {
    uint32_t first; /* index of the first sample */
    uint16_t n;
    uint16_t flags; /* ECHO_VALID, OUTPUT_LATE, OUTPUT_CLAMPED, ADC_SATURATED, TX_OVERRUN */
    uint8_t channels;
    uint32_t echo_tag, echo_idx;
    int16_t out_code;
    int16_t codes[DAQ_MAX_BLOCK * DAQ_MAX_CHANNELS];
} daq_block_t;

typedef struct {
    uint32_t tag;
    int16_t code;
} daq_output_t;

/* Counters and state for tests, the emulator and a debugger (daq_snapshot). */
typedef struct {
    uint32_t counter; /* index of the next sample */
    uint32_t flags;   /* the state bits of the device flags (ARMED, STREAMING, ...) */
    int32_t dac_code, limit_code, zero_code;
    uint32_t block_samples, watchdog_ms, output_delay, channels;
    uint32_t stream_first, host_progress, trip_idx;
    uint32_t echo_valid, applied_tag, applied_idx;
    uint32_t rx_frames, rx_errors, late_outputs, clamped_outputs, tx_overruns, watchdog_trips;
    uint32_t outputs_received, outputs_applied, commands, data_frames, samples, faults;
    uint32_t tx_pending;
    daq_decoder_stats_t decoder;
} daq_snapshot_t;

typedef struct {
    daq_identity_t id;

    /* -- configuration (main writes, only while not streaming; ISR reads) */
    volatile uint16_t block_samples, output_delay, req_delay, watchdog_ms;
    volatile uint8_t channels;

    /* -- shared state, changed inside a critical section */
    volatile bool streaming, armed, tripped, limits_set, faulted;
    volatile int16_t limit_code;
    volatile int16_t dac_code;
    volatile uint32_t stream_first;
    volatile uint32_t trip_idx;
    volatile uint32_t watchdog_trips; /* both contexts trip, always inside a critical section */
    volatile uint32_t faults;
    volatile uint32_t status_requests; /* ISR asks the main loop for a STATUS frame */

    /* -- ISR-owned */
    volatile uint32_t counter;
    volatile uint32_t applied_tag, applied_idx;
    volatile bool echo_valid;
    volatile uint32_t isr_late, clamped, applied, isr_overruns, samples;
    uint16_t blk_n;         /* samples in the block being filled */
    bool blk_drop;          /* the ring was full when this block began: it is lost */
    uint16_t isr_flags;     /* LATE/CLAMPED since the previous block, SAT of this one */
    uint16_t isr_carry;     /* TX_OVERRUN for the next block */

    /* -- block ring, ISR -> main */
    daq_block_t blocks[DAQ_BLOCK_RING];
    volatile uint32_t blk_head, blk_tail;

    /* -- output ring, main -> ISR */
    daq_output_t outs[DAQ_OUT_RING];
    volatile uint32_t out_head, out_tail;
    volatile uint32_t out_flush; /* main asks the ISR to forget queued outputs (START) */
    uint32_t out_flush_seen;

    /* -- main-owned */
    volatile uint32_t last_rx_us; /* read by the ISR's watchdog */
    volatile uint32_t host_progress;
    uint32_t last_queued; /* tag of the newest output queued (the queue is in tag order) */
    uint32_t status_done;
    uint32_t next_status_us, next_heartbeat_us;
    uint16_t tx_seq;
    uint16_t main_carry; /* flags owed to the next DATA frame (late, overrun) */
    uint32_t rx_frames, rx_errors, main_late, main_overruns, outputs_received, commands;
    uint32_t data_frames;
    uint32_t tx_len;
    uint8_t tx[DAQ_TX_BUF];
    uint8_t scratch[DAQ_MAX_FRAME];
    uint8_t rxbuf[64];
    daq_decoder_t dec;
} daq_t;

/* Power-on state: disarmed, DAC at the 0 V code, not streaming, no limits; one 0x00 staged
 * for the host.  Writes the DAC and the HV line once. */
void daq_init(daq_t *d, const daq_identity_t *id);

/* The main loop's work: send the blocks the ISR finished, read and handle host frames, the
 * watchdog, periodic STATUS/HEARTBEAT, push staged bytes to the link. */
void daq_poll(daq_t *d);

/* The sample ISR: latch sample s = counter (codes of every channel), then choose the output
 * for [s, s+1).  Returns the DAC code the port must write now. */
int16_t daq_isr(daq_t *d, const int16_t *adc);

/* The two halves of daq_isr, for a host-paced emulator that must wait for the host between
 * them.  daq_isr_sample returns true when it completed a block. */
bool daq_isr_sample(daq_t *d, const int16_t *adc);
int16_t daq_isr_output(daq_t *d);

/* Host-paced test mode only: hand over the partly filled block now (ISR context). */
void daq_isr_flush_block(daq_t *d);

/* The link is gone (USB reset/suspend, DTR drop): HV off at once, streaming stops, staged
 * bytes and a partial frame are forgotten.  Main loop. */
void daq_link_down(daq_t *d);

/* The watchdog's action now, whatever the timer: DAC to the 0 V code, HV off, latched
 * WATCHDOG_TRIPPED, STATUS.  Either context. */
void daq_watchdog_trip(daq_t *d);

/* A firmware fault the port detected (e.g. the sample ISR overran its period): HV off, FAULT
 * latched until reset (ARM is refused).  Either context. */
void daq_fault(daq_t *d);

/* Microseconds from now until daq_poll has timed work (watchdog, STATUS, HEARTBEAT); a main
 * loop that sleeps must wake by then. */
uint32_t daq_poll_due_us(const daq_t *d, uint32_t now);

/* Host-paced gate: may the ISR choose the output for the current slot (counter - 1), i.e. has
 * the host answered (OUTPUT or HEARTBEAT) sample counter - 1 - D, or is it before the stream?
 * *need gets that sample index. */
bool daq_host_answered(const daq_t *d, uint32_t *need);

void daq_snapshot(const daq_t *d, daq_snapshot_t *s);

#endif
