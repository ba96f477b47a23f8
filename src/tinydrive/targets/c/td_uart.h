/* td_uart.h: the CMSDK APB UART of the mps2-an386 board, polled (no interrupts).

   Registers (ARM, Cortex-M System Design Kit Technical Reference Manual, DDI 0479C, "APB UART"; as QEMU models
   them in hw/char/cmsdk-apb-uart.c): DATA 0x000 (write: transmit a byte; read: the byte received), STATE 0x004
   (bit 0 transmit buffer full, bit 1 receive buffer full, bits 2-3 overruns, write 1 to clear), CTRL 0x008
   (bit 0 transmit enable, bit 1 receive enable), BAUDDIV 0x010 (the APB clock divided by the baud rate, at
   least 16). The receive buffer holds one byte: QEMU holds back the next byte of the character device until
   it is read, so polling loses nothing there; a real UART at speed would need its interrupt and a ring. */
#ifndef TD_UART_H
#define TD_UART_H

#include <stdint.h>

/* UART0-UART4 of the AN385/AN386 FPGA images (ARM Application Note AN386, memory map; QEMU hw/arm/mps2.c,
   uartbase[]); QEMU's -serial options attach to them in this order */
#define TD_MPS2_UART0 0x40004000u
#define TD_MPS2_UART1 0x40005000u
#define TD_MPS2_UART2 0x40006000u
#define TD_MPS2_UART3 0x40007000u
#define TD_MPS2_UART4 0x40009000u
/* the APB clock of the UARTs: 25 MHz (QEMU hw/arm/mps2.c, SYSCLK_FRQ) */
#define TD_MPS2_PCLK_HZ 25000000u

#define TD_UART_DATA 0x000u
#define TD_UART_STATE 0x004u
#define TD_UART_CTRL 0x008u
#define TD_UART_INTSTATUS 0x00Cu /* read: the interrupts pending; write 1 to clear (bit 1: receive) */
#define TD_UART_BAUDDIV 0x010u
#define TD_UART_TX_FULL 0x1u
#define TD_UART_RX_FULL 0x2u
#define TD_UART_TX_ENABLE 0x1u
#define TD_UART_RX_ENABLE 0x2u
#define TD_UART_RX_INTERRUPT 0x8u /* CTRL bit 3: interrupt when a byte arrives */
#define TD_UART_RX_PENDING 0x2u   /* INTSTATUS bit 1 */
/* UART0's receive interrupt is external interrupt 0 (its transmit one 1): QEMU hw/arm/mps2.c, uartirq[] */
#define TD_UART0_RX_IRQ 0u
/* the NVIC's interrupt set-enable register for interrupts 0-31 (ARMv7-M Architecture Reference Manual,
   B3.4.4, NVIC_ISER0 at 0xE000E100) */
#define TD_NVIC_ISER0 (*(volatile uint32_t *)0xE000E100u)

#define TD_UART_REG(base, offset) (*(volatile uint32_t *)((base) + (offset)))

static void td_uart_init(uint32_t base, uint32_t baud)
{
    TD_UART_REG(base, TD_UART_BAUDDIV) = TD_MPS2_PCLK_HZ / baud;
    TD_UART_REG(base, TD_UART_CTRL) = TD_UART_TX_ENABLE | TD_UART_RX_ENABLE;
}

static void td_uart_put(uint32_t base, uint8_t byte)
{
    while (TD_UART_REG(base, TD_UART_STATE) & TD_UART_TX_FULL) {}
    TD_UART_REG(base, TD_UART_DATA) = byte;
}

static inline uint8_t td_uart_get(uint32_t base)
{
    while (!(TD_UART_REG(base, TD_UART_STATE) & TD_UART_RX_FULL)) {}
    return (uint8_t)TD_UART_REG(base, TD_UART_DATA);
}

#endif /* TD_UART_H */
