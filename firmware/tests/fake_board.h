/* A scripted board for the C tests: a settable clock, the DAC and HV line recorded, the link
 * as two byte buffers, the critical section's nesting checked. */
#ifndef FAKE_BOARD_H
#define FAKE_BOARD_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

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
void fake_rx(const uint8_t *p, size_t n);

#endif
