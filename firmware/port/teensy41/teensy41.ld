/* Teensy 4.1 (i.MX RT1062): execute in place from the 8 MB QSPI flash, RAM in OCRAM2. */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x60000000, LENGTH = 7936K
    OCRAM2 (rwx) : ORIGIN = 0x20200000, LENGTH = 512K
}

ENTRY(reset_handler)

SECTIONS
{
    .boot : {
        . = 0x200;  /* FlexSPI NOR configuration block: reserved, not built (startup.c) */
        . = 0x1000;
        KEEP(*(.ivt))
        KEEP(*(.bootdata))
        . = 0x2000;
    } > FLASH = 0xFF

    .text : {
        KEEP(*(.vectors))
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx*) } > FLASH

    _sidata = LOADADDR(.data);
    .data : {
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > OCRAM2 AT > FLASH

    .bss (NOLOAD) : {
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > OCRAM2

    _estack = ORIGIN(OCRAM2) + LENGTH(OCRAM2);
    _flash_image_len = LOADADDR(.data) + SIZEOF(.data) - ORIGIN(FLASH);
}
