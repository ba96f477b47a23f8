/* tinydrive firmware for the FRDM-K64F (MK64FN1M0VLL12): NXP K64 Sub-Family Reference Manual
   (K64P144M120SF5RM, rev. 2), ch. 4 "Memory Map": program flash 1 MB at 0x00000000, SRAM_L 64 KB at
   0x1FFF0000, SRAM_U 192 KB at 0x20000000 (an object may not straddle 0x20000000: data and stack use SRAM_U
   only); ch. 29.3.1: the flash configuration field, 16 bytes at 0x400, read at reset (security, protection). */
MEMORY
{
  VECTORS (rx) : ORIGIN = 0x00000000, LENGTH = 0x400
  FLASH_CONFIG (rx) : ORIGIN = 0x00000400, LENGTH = 0x10
  FLASH (rx) : ORIGIN = 0x00000410, LENGTH = 0x000FFBF0
  SRAM_L (rwx) : ORIGIN = 0x1FFF0000, LENGTH = 64K
  RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 192K
}
ENTRY(td_reset)
SECTIONS
{
  .vectors : { KEEP(*(.vectors)) } > VECTORS
  .flash_config : { KEEP(*(.flash_config)) } > FLASH_CONFIG
  .text : { *(.text*) } > FLASH
  .rodata : { *(.rodata*) } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  _td_data_load = LOADADDR(.data);
  .data : { _td_data_start = .; *(.data*) _td_data_end = .; } > RAM AT > FLASH
  .bss (NOLOAD) : { _td_bss_start = .; *(.bss*) *(COMMON) _td_bss_end = .; } > RAM
  _td_stack_top = ORIGIN(RAM) + LENGTH(RAM);
}
