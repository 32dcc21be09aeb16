/* Reset handler, vector table and boot header of the Teensy 4.1 image.
 *
 * The image sits in the QSPI flash at 0x60000000 (FlexSPI); the reset handler copies the code
 * and data to OCRAM2 (0x20200000, 512 KB, which needs no FlexRAM configuration) and runs from
 * there, so that the sample ISR sees no flash wait states.
 *
 * The i.MX RT boot ROM starts an image from serial NOR flash through three structures at fixed
 * offsets of the flash (reference manual, System Boot chapter, "Program image"): the FlexSPI
 * NOR configuration block at 0x0000 (flexspi_nor_config.c: the read command sequence of the
 * Teensy 4.1's flash chip), the image vector table (IVT) at 0x1000 and the boot data it points
 * to (here).  None of it has yet booted a board (docs/firmware.md). */
#include <stdint.h>
#include "imxrt1062.h"

extern uint32_t _sdata, _edata, _sidata, _sbss, _ebss, _estack, _flash_image_len;
extern uint32_t _stext, _etext, _sitext;
extern int main(void);
void pit_isr(void);
void reset_handler(void);

static void default_handler(void) {
    for (;;) {
    }
}

#define N_IRQ 160u
typedef void (*vector_t)(void);

__attribute__((section(".vectors"), used, aligned(1024)))
const vector_t vector_table[16u + N_IRQ] = {
    [0] = (vector_t)(uintptr_t)&_estack,
    [1] = reset_handler,
    [2] = default_handler, /* NMI */
    [3] = default_handler, /* HardFault: the HV line stays as it was -> see docs: pull-down */
    [4] = default_handler, [5] = default_handler, [6] = default_handler,
    [11] = default_handler, [12] = default_handler, [14] = default_handler,
    [15] = default_handler,
    [16u + IRQ_PIT] = pit_isr,
};

/* Boot data: image start, length, plugin flag. */
__attribute__((section(".bootdata"), used))
const uint32_t boot_data[3] = {0x60000000u, (uint32_t)(uintptr_t)&_flash_image_len, 0u};

/* IVT: header (tag 0xD1, length 0x0020 big-endian, version 0x41), entry, reserved, DCD,
 * boot data, self, CSF, reserved. */
__attribute__((section(".ivt"), used))
const uint32_t image_vector_table[8] = {
    0x412000D1u, (uint32_t)(uintptr_t)reset_handler, 0u, 0u,
    (uint32_t)(uintptr_t)boot_data, (uint32_t)(uintptr_t)image_vector_table, 0u, 0u};

/* Runs from flash (section .startup) before the code is in RAM: no calls until the copy. */
__attribute__((section(".startup"), used)) void reset_handler(void) {
    __asm__ volatile("cpsid i" ::: "memory");
    for (uint32_t *src = &_sitext, *dst = &_stext; dst < &_etext;) *dst++ = *src++;
    for (uint32_t *src = &_sidata, *dst = &_sdata; dst < &_edata;) *dst++ = *src++;
    for (uint32_t *dst = &_sbss; dst < &_ebss;) *dst++ = 0;
    SCB_CPACR |= 0xFu << 20; /* CP10, CP11: the FPU (the ABI is hard-float) */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    SCB_VTOR = (uint32_t)(uintptr_t)vector_table;
    __asm__ volatile("cpsie i" ::: "memory");
    main();
    for (;;) {
    }
}
