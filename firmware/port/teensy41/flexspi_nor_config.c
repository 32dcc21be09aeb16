/* The FlexSPI NOR configuration block of the Teensy 4.1 (flexspi_nor_config.h for the layout),
 * at flash offset 0 (section .flashconfig, first in the linker script's .boot).
 *
 * The flash: Winbond W25Q64JV-IQ, 64 Mbit (8 MiB) serial NOR on the i.MX RT1062's FlexSPI port
 * A1, quad I/O (PJRC's Teensy 4.1 schematic and product page).  Each value below names its
 * source:
 *   [W]   Winbond W25Q64JV datasheet: "Fast Read Quad I/O (EBh)" (command on IO0; the 24-bit
 *         address on IO0..IO3 in 6 clocks; mode bits M7..M0 in 2 clocks; 4 dummy clocks; data
 *         on IO0..IO3), 256-byte pages, 4 KB sectors, 64 KB blocks, 133 MHz maximum clock; the
 *         -IQ part's Quad Enable bit is set at the factory, so no configuration command is
 *         sent (PJRC's block sends none either).
 *   [RM]  IMXRT1060RM, System Boot chapter: the block's fields and their codes.
 *   [SDK] NXP MCUXpresso SDK, evkmimxrt1060 xip/evkmimxrt1060_flexspi_nor_config.c (the EVK's
 *         8 MB QSPI NOR, read with the same 0xEB command): tag and version constants, defaults.
 *   [PJRC] the values the Teensy 4 core library's teensy4/bootdata.c gives this very board
 *         (the block that boots every Teensy 4.1 sold): where the board's values differ from
 *         the EVK's, the board's are taken.
 * Written for this project from those facts; the struct and its initialiser are its own. */
#include "flexspi_nor_config.h"

#include <stddef.h>

_Static_assert(sizeof(flexspi_nor_config_t) == 512, "the configuration block is 512 bytes");
_Static_assert(offsetof(flexspi_nor_config_t, controller_misc_option) == 0x40, "layout");
_Static_assert(offsetof(flexspi_nor_config_t, sflash_a1_size) == 0x50, "layout");
_Static_assert(offsetof(flexspi_nor_config_t, busy_bit_polarity) == 0x7E, "layout");
_Static_assert(offsetof(flexspi_nor_config_t, lut) == 0x80, "layout");
_Static_assert(offsetof(flexspi_nor_config_t, lut_custom_seq) == 0x180, "layout");
_Static_assert(offsetof(flexspi_nor_config_t, page_size) == 0x1C0, "layout");
_Static_assert(offsetof(flexspi_nor_config_t, ipcmd_serial_clk_freq) == 0x1C8, "layout");
_Static_assert(offsetof(flexspi_nor_config_t, block_size) == 0x1D0, "layout");

__attribute__((section(".flashconfig"), used))
const flexspi_nor_config_t flexspi_nor_config = {
    .tag = FLEXSPI_CFG_TAG,       /* [RM] [SDK] "FCFB" */
    .version = 0x56010000u,       /* 'V' 1.0.0: [PJRC] (the SDK writes 1.4.0; the board boots
                                     with 1.0.0, which asks the ROM for the fewest fields) */
    .read_sample_clk_src = 1,     /* loopback from the DQS pad: [RM] code 1, [SDK] and [PJRC] */
    .cs_hold_time = 1,            /* [PJRC] (the SDK's EVK: 3) */
    .cs_setup_time = 2,           /* [PJRC] (the SDK's EVK: 3) */
    .column_address_width = 0,    /* serial NOR has no column address [RM] */
    .controller_misc_option = 0,  /* SDR, single-ended clock, no pad overrides [SDK] [PJRC] */
    .device_type = 1,             /* serial NOR [RM] */
    .sflash_pad_type = 4,         /* quad [W] [PJRC] */
    .serial_clk_freq = 6,         /* 100 MHz [RM] code 6, [SDK] and [PJRC]; below [W]'s 133 */
    .lut_custom_seq_enable = 0,   /* [RM]: only for devices whose program/erase needs more than
                                     one sequence; PJRC's block sets 1 with an empty custom
                                     table, which the ROM's read at boot does not use */
    .sflash_a1_size = 8u * 1024u * 1024u, /* 64 Mbit [W], on port A1 [PJRC] */
    .lut = {
        /* sequence 0, the read the ROM (and then the XIP accesses) use: 0xEB on one pad, the
           24-bit address on four, mode bits 0xFF on four (M5..M4 not 10: no continuous read
           mode [W]), 4 dummy clocks, then data on four pads [W].  [PJRC] encodes the same. */
        [0] = FLEXSPI_LUT(FLEXSPI_OP_CMD, FLEXSPI_PADS_1, 0xEB, FLEXSPI_OP_RADDR, FLEXSPI_PADS_4, 24),
        [1] = FLEXSPI_LUT(FLEXSPI_OP_MODE8, FLEXSPI_PADS_4, 0xFF, FLEXSPI_OP_DUMMY, FLEXSPI_PADS_4, 4),
        [2] = FLEXSPI_LUT(FLEXSPI_OP_READ, FLEXSPI_PADS_4, 1, FLEXSPI_OP_STOP, FLEXSPI_PADS_1, 0),
    },
    .page_size = 256,             /* [W] */
    .sector_size = 4096,          /* [W] */
    .ipcmd_serial_clk_freq = 1,   /* 30 MHz for IP commands [RM] code 1, [PJRC] */
    .is_uniform_block_size = 0,   /* sectors (4 KB) and blocks (64 KB) differ [W] */
    .block_size = 64u * 1024u,    /* [W] [PJRC] */
};
