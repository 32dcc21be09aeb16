/* MPS2 AN500 under QEMU: code in ZBT SSRAM1, data and stack in SSRAM2/3 (loaded by QEMU). */
MEMORY
{
    SSRAM1 (rx) : ORIGIN = 0x00000000, LENGTH = 4M
    SSRAM23 (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}
ENTRY(reset_handler)
SECTIONS
{
    .text : { KEEP(*(.vectors)) *(.text*) *(.rodata*) . = ALIGN(4); } > SSRAM1
    .ARM.exidx : { *(.ARM.exidx*) } > SSRAM1
    .data : { *(.data*) . = ALIGN(4); } > SSRAM23
    .bss (NOLOAD) : { _sbss = .; *(.bss*) *(COMMON) . = ALIGN(4); _ebss = .; } > SSRAM23
    _estack = ORIGIN(SSRAM23) + LENGTH(SSRAM23);
}
