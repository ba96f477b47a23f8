/* td_hal_nucleo_l476rg.h: the car's controller on an ST NUCLEO-L476RG (STM32L476RG), a one-board car: the
   student runs beside the controller (TD_ONE_BOARD), so there is no accelerator link.

   Its links (ST RM0351 rev. 9, and the NUCLEO-64 user manual UM1724):
     the PC     USART2 on PA2 (TX) / PA3 (RX), AF7: the ST-LINK debug probe's virtual serial port
     the world  USART1 on PA9 (TX) / PA10 (RX), AF7: Arduino D8 / D2 (a replayed camera stream on the bench;
                on a car, the camera's ADC and the servo's PWM take its place)
   both 115200 8N1, received by interrupt into the rings. The core runs at its reset clock, MSI 4 MHz
   (RM0351 6.2.3); raising it to 80 MHz (the PLL, and 4 flash wait states) is the team's clock set-up, and
   changes TD_L4_PCLK_HZ. The independent watchdog is off at reset (option byte IWDG_SW = 1, the default). */
#define TD_ONE_BOARD 1

/* Reset and clock control (RM0351 6.4): RCC at 0x40021000 */
#define TD_L4_RCC_AHB2ENR (*(volatile uint32_t *)0x4002104Cu)  /* 6.4.17: bit 0 GPIOAEN */
#define TD_L4_RCC_APB1ENR1 (*(volatile uint32_t *)0x40021058u) /* 6.4.19: bit 17 USART2EN */
#define TD_L4_RCC_APB2ENR (*(volatile uint32_t *)0x40021060u)  /* 6.4.21: bit 14 USART1EN */
/* GPIOA (RM0351 8.5): MODER at 0x48000000 (2 bits a pin, 10 = alternate function), AFRL +0x20, AFRH +0x24 */
#define TD_L4_GPIOA_MODER (*(volatile uint32_t *)0x48000000u)
#define TD_L4_GPIOA_AFRL (*(volatile uint32_t *)0x48000020u)
#define TD_L4_GPIOA_AFRH (*(volatile uint32_t *)0x48000024u)
/* USART (RM0351 40.8): USART1 at 0x40013800, USART2 at 0x40004400 */
#define TD_L4_USART1 0x40013800u
#define TD_L4_USART2 0x40004400u
#define TD_L4_USART_CR1 0x00u
#define TD_L4_USART_BRR 0x0Cu
#define TD_L4_USART_ISR 0x1Cu
#define TD_L4_USART_ICR 0x20u
#define TD_L4_USART_RDR 0x24u
#define TD_L4_USART_TDR 0x28u
#define TD_L4_CR1_UE (1u << 0)
#define TD_L4_CR1_RE (1u << 2)
#define TD_L4_CR1_TE (1u << 3)
#define TD_L4_CR1_RXNEIE (1u << 5)
#define TD_L4_ISR_ORE (1u << 3)
#define TD_L4_ISR_RXNE (1u << 5)
#define TD_L4_ISR_TXE (1u << 7)
#define TD_L4_REG(base, offset) (*(volatile uint32_t *)((base) + (offset)))
/* the USART interrupts (RM0351 11.3, Table 58): USART1 37, USART2 38 */
#define TD_L4_USART1_IRQ 37
#define TD_L4_USART2_IRQ 38
#define TD_NVIC_ISER(n) (*(volatile uint32_t *)(0xE000E100u + 4u * (n)))
/* the USARTs' clock at reset: PCLK1 = PCLK2 = MSI 4 MHz */
#define TD_L4_PCLK_HZ 4000000u
#define TD_SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define TD_SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define TD_SYST_CVR (*(volatile uint32_t *)0xE000E018u)

void td_board_early(void) {}

static const uint32_t td_uart_base[TD_PORTS] = {TD_L4_USART1, 0u, TD_L4_USART2}; /* world, (none), PC */

static int td_hal_ready(int n) { return (TD_L4_REG(td_uart_base[n], TD_L4_USART_ISR) & TD_L4_ISR_RXNE) != 0; }

static void td_rx(int n)
{
    const uint32_t base = td_uart_base[n];
    if (TD_L4_REG(base, TD_L4_USART_ISR) & TD_L4_ISR_ORE) TD_L4_REG(base, TD_L4_USART_ICR) = TD_L4_ISR_ORE;
    while (td_hal_ready(n)) td_ring_push(n, (uint8_t)TD_L4_REG(base, TD_L4_USART_RDR));
}
void td_usart1_irq(void) { td_rx(TD_WORLD); }
void td_usart2_irq(void) { td_rx(TD_PC); }
void td_systick(void) { ++td_ms; }

/* external interrupts 0-38 after startup.c's 16 vectors */
__attribute__((section(".vectors"), used))
static const void *const td_irq_vectors[39] = {
    [0 ... 38] = (const void *)td_fault,
    [TD_L4_USART1_IRQ] = (const void *)td_usart1_irq,
    [TD_L4_USART2_IRQ] = (const void *)td_usart2_irq,
};

static void td_l4_usart(uint32_t base)
{
    TD_L4_REG(base, TD_L4_USART_CR1) = 0;
    TD_L4_REG(base, TD_L4_USART_BRR) = (TD_L4_PCLK_HZ + TD_LINK_BAUD / 2u) / TD_LINK_BAUD; /* 35: 114,286 baud */
    TD_L4_REG(base, TD_L4_USART_CR1) = TD_L4_CR1_UE | TD_L4_CR1_RE | TD_L4_CR1_TE | TD_L4_CR1_RXNEIE;
}

static void td_hal_init(void)
{
    TD_L4_RCC_AHB2ENR |= 1u << 0;
    TD_L4_RCC_APB1ENR1 |= 1u << 17;
    TD_L4_RCC_APB2ENR |= 1u << 14;
    /* PA2, PA3, PA9, PA10 to alternate function 7 */
    TD_L4_GPIOA_MODER = (TD_L4_GPIOA_MODER & ~((3u << 4) | (3u << 6) | (3u << 18) | (3u << 20))) |
                        (2u << 4) | (2u << 6) | (2u << 18) | (2u << 20);
    TD_L4_GPIOA_AFRL = (TD_L4_GPIOA_AFRL & ~((0xFu << 8) | (0xFu << 12))) | (7u << 8) | (7u << 12);
    TD_L4_GPIOA_AFRH = (TD_L4_GPIOA_AFRH & ~((0xFu << 4) | (0xFu << 8))) | (7u << 4) | (7u << 8);
    td_l4_usart(TD_L4_USART1);
    td_l4_usart(TD_L4_USART2);
    TD_NVIC_ISER(1) = (1u << (TD_L4_USART1_IRQ - 32)) | (1u << (TD_L4_USART2_IRQ - 32));
    TD_SYST_RVR = TD_L4_PCLK_HZ / 1000u - 1u;
    TD_SYST_CVR = 0;
    TD_SYST_CSR = 0x7u;
}

static void td_hal_put(int port, uint8_t byte)
{
    const uint32_t base = td_uart_base[port];
    if (!base) return;
    while (!(TD_L4_REG(base, TD_L4_USART_ISR) & TD_L4_ISR_TXE)) {}
    TD_L4_REG(base, TD_L4_USART_TDR) = byte;
}

/* sleep until an interrupt; first take what the USARTs hold while the rings have room (the interrupt does
   the same; an emulator without interrupts, tinydrive/car/boards.py, relies on this) */
__attribute__((noinline)) void td_hal_idle(void)
{
    __asm__ volatile("cpsid i" ::: "memory");
    while (td_ring_room(TD_PC) && td_hal_ready(TD_PC)) td_ring_push(TD_PC, (uint8_t)TD_L4_REG(td_uart_base[TD_PC], TD_L4_USART_RDR));
    while (td_ring_room(TD_WORLD) && td_hal_ready(TD_WORLD))
        td_ring_push(TD_WORLD, (uint8_t)TD_L4_REG(td_uart_base[TD_WORLD], TD_L4_USART_RDR));
    if (td_rings_empty()) __asm__ volatile("wfi" ::: "memory");
    __asm__ volatile("cpsie i" ::: "memory");
}
