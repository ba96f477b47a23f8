/* tinydrive firmware: QEMU mps2-an386 memory map (code SSRAM at 0, SRAM at 0x20000000) */
MEMORY
{
  CODE (rx) : ORIGIN = 0x00000000, LENGTH = 4M
  RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}
ENTRY(td_reset)
SECTIONS
{
  .vectors : { KEEP(*(.vectors)) } > CODE
  .text : { *(.text*) } > CODE
  .rodata : { *(.rodata*) } > CODE
  .ARM.exidx : { *(.ARM.exidx*) } > CODE
  _td_data_load = LOADADDR(.data);
  .data : { _td_data_start = .; *(.data*) _td_data_end = .; } > RAM AT > CODE
  .bss (NOLOAD) : { _td_bss_start = .; *(.bss*) *(COMMON) _td_bss_end = .; } > RAM
  _td_stack_top = ORIGIN(RAM) + LENGTH(RAM);
}
