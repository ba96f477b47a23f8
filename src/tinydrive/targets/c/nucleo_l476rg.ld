/* tinydrive firmware for the NUCLEO-L476RG (STM32L476RG): ST RM0351 (rev. 9), 2.2.2 "Memory map" and 2.4
   "Embedded SRAM": flash 1 MB at 0x08000000 (the boot address with BOOT0 low), SRAM1 96 KB at 0x20000000,
   SRAM2 32 KB at 0x10000000 (aliased at 0x20018000); data and stack in SRAM1. */
MEMORY
{
  FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 96K
  SRAM2 (rwx) : ORIGIN = 0x10000000, LENGTH = 32K
}
ENTRY(td_reset)
SECTIONS
{
  .vectors : { KEEP(*(.vectors)) } > FLASH
  .text : { *(.text*) } > FLASH
  .rodata : { *(.rodata*) } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  _td_data_load = LOADADDR(.data);
  .data : { _td_data_start = .; *(.data*) _td_data_end = .; } > RAM AT > FLASH
  .bss (NOLOAD) : { _td_bss_start = .; *(.bss*) *(COMMON) _td_bss_end = .; } > RAM
  _td_stack_top = ORIGIN(RAM) + LENGTH(RAM);
}
