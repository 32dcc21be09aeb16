/* The FlexSPI NOR configuration block: the 512 bytes at offset 0 of the boot flash through
 * which the i.MX RT1062's boot ROM learns how to read the image (IMXRT1060RM, System Boot
 * chapter, "Serial NOR configuration block" and the FlexSPI configuration block table it
 * extends).  The layout below is that table's, offset by offset; the field names are this
 * project's.  The same layout is in NXP's SDK (each board's xip/<board>_flexspi_nor_config.h), which
 * it was checked against. */
#ifndef FLEXSPI_NOR_CONFIG_H
#define FLEXSPI_NOR_CONFIG_H

#include <stdint.h>

/* a LUT instruction (IMXRT1060RM, FlexSPI chapter, "Look Up Table"): opcode in bits 15:10,
 * number of pads (0: 1, 1: 2, 2: 4, 3: 8) in bits 9:8, operand in 7:0; two per 32-bit word,
 * the first in the low half */
#define FLEXSPI_INSTR(opcode, pads, operand) \
    ((uint32_t)((((opcode) & 0x3Fu) << 10) | (((pads) & 3u) << 8) | ((operand) & 0xFFu)))
#define FLEXSPI_LUT(op0, pads0, arg0, op1, pads1, arg1) \
    (FLEXSPI_INSTR(op0, pads0, arg0) | (FLEXSPI_INSTR(op1, pads1, arg1) << 16))
/* opcodes (ibid., "Instruction set"): SDR forms */
#define FLEXSPI_OP_STOP 0x00u
#define FLEXSPI_OP_CMD 0x01u   /* send the operand as a command byte */
#define FLEXSPI_OP_RADDR 0x02u /* send the row address, operand = its bits */
#define FLEXSPI_OP_MODE8 0x07u /* send the operand as 8 mode bits */
#define FLEXSPI_OP_READ 0x09u  /* read data (length from the AHB access) */
#define FLEXSPI_OP_DUMMY 0x0Cu /* operand = dummy cycles */
#define FLEXSPI_PADS_1 0u
#define FLEXSPI_PADS_4 2u

typedef struct {
    /* 0x000: the FlexSPI memory configuration */
    uint32_t tag;                   /* 0x000 'FCFB' */
    uint32_t version;               /* 0x004 'V', major, minor, bugfix */
    uint32_t reserved0;             /* 0x008 */
    uint8_t read_sample_clk_src;    /* 0x00C 0 internal loopback, 1 loopback from DQS pad, 3 DQS */
    uint8_t cs_hold_time;           /* 0x00D serial clock cycles */
    uint8_t cs_setup_time;          /* 0x00E */
    uint8_t column_address_width;   /* 0x00F 0 for serial NOR */
    uint8_t device_mode_cfg_enable; /* 0x010 */
    uint8_t device_mode_type;       /* 0x011 */
    uint16_t wait_time_cfg_commands; /* 0x012 */
    uint32_t device_mode_seq;       /* 0x014 */
    uint32_t device_mode_arg;       /* 0x018 */
    uint8_t config_cmd_enable;      /* 0x01C */
    uint8_t config_mode_type[3];    /* 0x01D */
    uint32_t config_cmd_seqs[3];    /* 0x020 */
    uint32_t reserved1;             /* 0x02C */
    uint32_t config_cmd_args[3];    /* 0x030 */
    uint32_t reserved2;             /* 0x03C */
    uint32_t controller_misc_option; /* 0x040 */
    uint8_t device_type;            /* 0x044 1 serial NOR */
    uint8_t sflash_pad_type;        /* 0x045 1, 2, 4 or 8 data pads */
    uint8_t serial_clk_freq;        /* 0x046 1 30 MHz, 2 50, 3 60, 4 75, 5 80, 6 100, 7 120,
                                        8 133, 9 166 MHz */
    uint8_t lut_custom_seq_enable;  /* 0x047 */
    uint32_t reserved3[2];          /* 0x048 */
    uint32_t sflash_a1_size;        /* 0x050 bytes */
    uint32_t sflash_a2_size;        /* 0x054 */
    uint32_t sflash_b1_size;        /* 0x058 */
    uint32_t sflash_b2_size;        /* 0x05C */
    uint32_t cs_pad_override;       /* 0x060 */
    uint32_t sclk_pad_override;     /* 0x064 */
    uint32_t data_pad_override;     /* 0x068 */
    uint32_t dqs_pad_override;      /* 0x06C */
    uint32_t timeout_ms;            /* 0x070 */
    uint32_t command_interval;      /* 0x074 */
    uint16_t data_valid_time[2];    /* 0x078 */
    uint16_t busy_offset;           /* 0x07C */
    uint16_t busy_bit_polarity;     /* 0x07E */
    uint32_t lut[64];               /* 0x080 16 sequences of 4 words; sequence 0 is the read */
    uint32_t lut_custom_seq[12];    /* 0x180 */
    uint32_t reserved4[4];          /* 0x1B0 */
    /* 0x1C0: the serial NOR part */
    uint32_t page_size;             /* 0x1C0 */
    uint32_t sector_size;           /* 0x1C4 */
    uint8_t ipcmd_serial_clk_freq;  /* 0x1C8 same codes as serial_clk_freq */
    uint8_t is_uniform_block_size;  /* 0x1C9 */
    uint8_t reserved5[2];           /* 0x1CA */
    uint8_t serial_nor_type;        /* 0x1CC */
    uint8_t need_exit_nocmd_mode;   /* 0x1CD */
    uint8_t half_clk_for_non_read_cmd; /* 0x1CE */
    uint8_t need_restore_nocmd_mode; /* 0x1CF */
    uint32_t block_size;            /* 0x1D0 */
    uint32_t reserved6[11];         /* 0x1D4 .. 0x1FF */
} flexspi_nor_config_t;

#define FLEXSPI_CFG_TAG 0x42464346u /* "FCFB" as the bytes at offset 0 */

extern const flexspi_nor_config_t flexspi_nor_config;

#endif
