/* Teensy 4.1 (i.MX RT1062): the image in the 8 MB QSPI flash; code, data and stack in OCRAM2. */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x60000000, LENGTH = 7936K
    OCRAM2 (rwx) : ORIGIN = 0x20200000, LENGTH = 512K
}

ENTRY(reset_handler)

SECTIONS
{
    .boot : {
        KEEP(*(.flashconfig))  /* FlexSPI NOR configuration block (flexspi_nor_config.c) */
        . = 0x200;
        . = 0x1000;
        KEEP(*(.ivt))
        KEEP(*(.bootdata))
        . = 0x2000;
    } > FLASH = 0xFF

    .flashtext : {
        KEEP(*(.vectors))
        KEEP(*(.startup))
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx*) } > FLASH

    /* the code runs from OCRAM2, copied there by reset_handler: no flash wait states in the
       sample ISR, whatever the state of the caches */
    _sitext = LOADADDR(.text);
    .text : {
        _stext = .;
        *(.text*)
        . = ALIGN(4);
        _etext = .;
    } > OCRAM2 AT > FLASH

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
