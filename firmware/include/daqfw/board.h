/* The board interface: everything a port implements for the DAQ firmware core (daq.h).
 *
 * Two contexts call into a port: the sample ISR (a 20 kHz hardware timer) and the main loop
 * (USB side).  The core calls board_dac_write and board_hv_enable from both, inside a
 * critical section when it is the main loop; the rest from the main loop only.
 * board_adc_sample is not called by the core: the port's timer ISR calls it, hands the codes
 * to daq_isr and writes the DAC code daq_isr returns with board_dac_write. */
#ifndef DAQFW_BOARD_H
#define DAQFW_BOARD_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/* Latch one conversion of every channel (channel 0: MS3110 Vout, 1: HV monitor) as int16 codes
 * of the channel's range, -32768 = lo, +32767 = hi (the rails).  Port ISR only. */
void board_adc_sample(int16_t *codes);

/* Put this code on the amplifier-input DAC now (-32768 = lo of the DAC range). */
void board_dac_write(int16_t code);

/* The amplifier's HV-enable line (true = on). */
void board_hv_enable(bool on);

/* Host link (USB CDC): bytes received, at most max, without blocking; 0 if none. */
size_t board_link_read(uint8_t *buf, size_t max);

/* Host link: queue up to n bytes for the host without blocking; returns how many it took
 * (fewer when its FIFO is full; the core keeps the rest and retries). */
size_t board_link_write(const uint8_t *buf, size_t n);

/* A free-running microsecond clock, independent of the sample timer (wraps after 71.6 min;
 * the core only takes differences). */
uint32_t board_time_us(void);

/* Critical section against the sample ISR: mask it, return the previous state; restore it.
 * Nestable. */
uint32_t board_irq_save(void);
void board_irq_restore(uint32_t state);

/* Order memory accesses: data written before it is seen before the ring index written after
 * it (a compiler barrier, plus DMB on a core with a write buffer). */
void board_barrier(void);

#endif
