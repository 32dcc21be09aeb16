/* The board interface's critical section and barrier for any ARMv7-M core (both Arm ports):
 * PRIMASK masks every configurable interrupt, so the sample ISR too; DMB orders memory. */
#include <stdint.h>

#include "daqfw/board.h"

uint32_t board_irq_save(void) {
    uint32_t primask;
    __asm__ volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask)::"memory");
    return primask;
}

void board_irq_restore(uint32_t state) {
    __asm__ volatile("msr primask, %0" ::"r"(state) : "memory");
}

void board_barrier(void) { __asm__ volatile("dmb" ::: "memory"); }
