/* A scripted board for the C tests: a settable clock, the DAC and HV line recorded, the link
 * as two byte buffers, the critical section's nesting checked. */
#ifndef FAKE_BOARD_H
#define FAKE_BOARD_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "daqfw/daq.h"

#define FAKE_LINK_SIZE (1u << 20)

struct fake_board {
    uint32_t time_us;
    int16_t dac;
    uint32_t dac_writes;
    bool hv;
    uint32_t hv_writes;
    uint8_t rx[FAKE_LINK_SIZE];
    size_t rx_len, rx_pos;
    uint8_t tx[FAKE_LINK_SIZE];
    size_t tx_len;
    size_t tx_room; /* bytes board_link_write still accepts */
    int irq_depth, irq_unbalanced;
};

extern struct fake_board fake;

void fake_reset(void);
/* A 20 kHz board of two channels (0..5 V, 0..10 V), DAC 0..10 V, blocks up to 100, delay up
 * to 64, watchdog 50 ms, named "unit-test". */
daq_identity_t fake_identity(void);

void fake_rx(const uint8_t *p, size_t n);

#endif
