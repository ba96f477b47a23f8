/* td_hal_mps2.h: the car's controller on QEMU's mps2-an386 board (td_controller.c's board layer).

   Its links on the board's CMSDK APB UARTs (td_uart.h): UART0 the world, UART1 the accelerator, UART2 the PC,
   each received by its interrupt into the port's ring; SysTick counts milliseconds (the watchdog). */
#include "td_uart.h"

#define TD_ONE_BOARD 0

/* SysTick (ARMv7-M Architecture Reference Manual, B3.3.2: SYST_CSR 0xE000E010, SYST_RVR 0xE000E014,
   SYST_CVR 0xE000E018; CSR bit 0 enable, bit 1 interrupt, bit 2 the processor clock) */
#define TD_SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define TD_SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define TD_SYST_CVR (*(volatile uint32_t *)0xE000E018u)
/* the mps2-an386's core clock, 25 MHz (QEMU hw/arm/mps2.c, SYSCLK_FRQ): one tick a millisecond */
#define TD_CORE_HZ 25000000u

static const uint32_t td_uart_base[TD_PORTS] = {TD_MPS2_UART0, TD_MPS2_UART1, TD_MPS2_UART2};

static void td_rx(int n)
{
    const uint32_t base = td_uart_base[n];
    TD_UART_REG(base, TD_UART_INTSTATUS) = TD_UART_RX_PENDING;
    while (TD_UART_REG(base, TD_UART_STATE) & TD_UART_RX_FULL) td_ring_push(n, (uint8_t)TD_UART_REG(base, TD_UART_DATA));
}
void td_uart0_rx(void) { td_rx(0); }
void td_uart1_rx(void) { td_rx(1); }
void td_uart2_rx(void) { td_rx(2); }
void td_systick(void) { ++td_ms; }

/* external interrupts 0-4 after startup.c's 16 vectors: the receive interrupts of UART0, 1 and 2 are 0, 2
   and 4, their transmit ones 1, 3 and 5 (QEMU hw/arm/mps2.c, uartirq[]; not enabled) */
__attribute__((section(".vectors"), used))
static const void *const td_irq_vectors[5] = {(const void *)td_uart0_rx, (const void *)td_fault,
                                              (const void *)td_uart1_rx, (const void *)td_fault,
                                              (const void *)td_uart2_rx};

static void td_hal_init(void)
{
    int n;
    for (n = 0; n < TD_PORTS; ++n) {
        td_uart_init(td_uart_base[n], TD_LINK_BAUD);
        TD_UART_REG(td_uart_base[n], TD_UART_CTRL) |= TD_UART_RX_INTERRUPT;
    }
    TD_NVIC_ISER0 = (1u << 0) | (1u << 2) | (1u << 4);
    TD_SYST_RVR = TD_CORE_HZ / 1000u - 1u;
    TD_SYST_CVR = 0;
    TD_SYST_CSR = 0x7u;
}

static void td_hal_put(int port, uint8_t byte) { td_uart_put(td_uart_base[port], byte); }

/* sleep until an interrupt (a byte or the millisecond tick) */
static void td_hal_idle(void)
{
    __asm__ volatile("cpsid i" ::: "memory");
    if (td_rings_empty()) __asm__ volatile("wfi" ::: "memory");
    __asm__ volatile("cpsie i" ::: "memory");
}
