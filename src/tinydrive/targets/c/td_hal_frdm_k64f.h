/* td_hal_frdm_k64f.h: the car's controller on an NXP FRDM-K64F (MK64FN1M0VLL12), a one-board car: the student
   runs beside the controller (TD_ONE_BOARD), so there is no accelerator link.

   Its links (NXP K64 Sub-Family Reference Manual, K64P144M120SF5RM rev. 2, and the FRDM-K64F schematic):
     the PC     UART0 on PTB16 (RX) / PTB17 (TX), ALT3: the OpenSDA debug probe's virtual serial port
     the world  UART1 on PTC3 (RX) / PTC4 (TX), ALT3: header J1 (a replayed camera stream on the bench;
                on a car, the camera's ADC and the servo's PWM take its place)
   both 115200 8N1, received by interrupt into the rings. The core runs at its reset clock: FEI mode, the FLL
   at 640 x the 32.768 kHz slow internal reference, 20.97 MHz (ch. 25.4.1.1); raising it to 120 MHz (PEE from
   the board's 50 MHz clock) is the team's clock set-up, and changes TD_K64_CORE_HZ. */
#define TD_ONE_BOARD 1

/* System Integration Module (ch. 12.2): clock gates */
#define TD_K64_SIM_SCGC4 (*(volatile uint32_t *)0x40048034u) /* 12.2.8: bit 10 UART0, bit 11 UART1 */
#define TD_K64_SIM_SCGC5 (*(volatile uint32_t *)0x40048038u) /* 12.2.9: bit 10 PORTB, bit 11 PORTC */
#define TD_K64_SCGC4_UART0 (1u << 10)
#define TD_K64_SCGC4_UART1 (1u << 11)
#define TD_K64_SCGC5_PORTB (1u << 10)
#define TD_K64_SCGC5_PORTC (1u << 11)
/* Port control (ch. 11.5.1): PORTx_PCRn at 0x4004A000 (PORTB) / 0x4004B000 (PORTC) + 4 n; MUX bits 10-8 */
#define TD_K64_PORTB_PCR(n) (*(volatile uint32_t *)(0x4004A000u + 4u * (n)))
#define TD_K64_PORTC_PCR(n) (*(volatile uint32_t *)(0x4004B000u + 4u * (n)))
#define TD_K64_PCR_ALT3 (3u << 8)
/* UART (ch. 52.3): UART0 at 0x4006A000, UART1 at 0x4006B000; 8-bit registers */
#define TD_K64_UART0 0x4006A000u
#define TD_K64_UART1 0x4006B000u
#define TD_K64_UART_BDH 0x0u
#define TD_K64_UART_BDL 0x1u
#define TD_K64_UART_C2 0x3u
#define TD_K64_UART_S1 0x4u
#define TD_K64_UART_D 0x7u
#define TD_K64_UART_C4 0xAu
#define TD_K64_C2_RE (1u << 2)
#define TD_K64_C2_TE (1u << 3)
#define TD_K64_C2_RIE (1u << 5)
#define TD_K64_S1_RDRF (1u << 5)
#define TD_K64_S1_TDRE (1u << 7)
#define TD_K64_S1_ERRORS 0x0Fu /* PF, FE, NF, OR: cleared by reading S1 then D */
#define TD_K64_REG8(base, offset) (*(volatile uint8_t *)((base) + (offset)))
/* the UART status interrupts (ch. 3.3.2.3, interrupt channel assignments): UART0 31, UART1 33 */
#define TD_K64_UART0_IRQ 31
#define TD_K64_UART1_IRQ 33
/* NVIC set-enable registers (ARMv7-M Architecture Reference Manual, B3.4.4): ISER0 0xE000E100, ISER1 +4 */
#define TD_NVIC_ISER(n) (*(volatile uint32_t *)(0xE000E100u + 4u * (n)))
/* Watchdog (ch. 23.7): STCTRLH at 0x40052000 (bit 0 WDOGEN), UNLOCK at 0x4005200E (0xC520 then 0xD928) */
#define TD_K64_WDOG_STCTRLH (*(volatile uint16_t *)0x40052000u)
#define TD_K64_WDOG_UNLOCK (*(volatile uint16_t *)0x4005200Eu)
/* the core clock at reset (ch. 25.4.1.1, FEI: DRST_DRS 0, DMX32 0, FLL factor 640 x 32768 Hz) */
#define TD_K64_CORE_HZ 20971520u
/* SysTick (ARMv7-M Architecture Reference Manual, B3.3.2) */
#define TD_SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define TD_SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define TD_SYST_CVR (*(volatile uint32_t *)0xE000E018u)

/* the flash configuration field at 0x400 (ch. 29.3.1): backdoor key and protection all erased (0xFF),
   FSEC 0xFE (unsecured, mass erase enabled), FOPT, FEPROT, FDPROT 0xFF */
__attribute__((section(".flash_config"), used))
static const uint8_t td_flash_config[16] = {0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF,
                                            0xFF, 0xFF, 0xFF, 0xFF, 0xFE, 0xFF, 0xFF, 0xFF};

/* the watchdog runs at reset: unlock it and clear WDOGEN before it bites (ch. 23.3.1; within 256 bus clocks
   of the unlock) */
void td_board_early(void)
{
    TD_K64_WDOG_UNLOCK = 0xC520u;
    TD_K64_WDOG_UNLOCK = 0xD928u;
    TD_K64_WDOG_STCTRLH = 0x01D2u;
}

static const uint32_t td_uart_base[TD_PORTS] = {TD_K64_UART1, 0u, TD_K64_UART0}; /* world, (none), PC */

static int td_hal_ready(int n) { return (TD_K64_REG8(td_uart_base[n], TD_K64_UART_S1) & TD_K64_S1_RDRF) != 0; }

static void td_rx(int n)
{
    while (td_hal_ready(n)) td_ring_push(n, TD_K64_REG8(td_uart_base[n], TD_K64_UART_D));
}
void td_uart0_status(void) { td_rx(TD_PC); }
void td_uart1_status(void) { td_rx(TD_WORLD); }
void td_systick(void) { ++td_ms; }

/* external interrupts 0-33 after startup.c's 16 vectors */
__attribute__((section(".vectors"), used))
static const void *const td_irq_vectors[34] = {
    [0 ... 33] = (const void *)td_fault,
    [TD_K64_UART0_IRQ] = (const void *)td_uart0_status,
    [TD_K64_UART1_IRQ] = (const void *)td_uart1_status,
};

/* 115200 baud from the 20.97 MHz UART clock (ch. 52.4.3): SBR = 11, BRFA = 12, 115,228 baud (+0.02 %) */
static void td_k64_uart(uint32_t base)
{
    TD_K64_REG8(base, TD_K64_UART_C2) = 0;
    TD_K64_REG8(base, TD_K64_UART_BDH) = 0;
    TD_K64_REG8(base, TD_K64_UART_BDL) = 11;
    TD_K64_REG8(base, TD_K64_UART_C4) = 12;
    TD_K64_REG8(base, TD_K64_UART_C2) = TD_K64_C2_TE | TD_K64_C2_RE | TD_K64_C2_RIE;
}

static void td_hal_init(void)
{
    TD_K64_SIM_SCGC5 |= TD_K64_SCGC5_PORTB | TD_K64_SCGC5_PORTC;
    TD_K64_SIM_SCGC4 |= TD_K64_SCGC4_UART0 | TD_K64_SCGC4_UART1;
    TD_K64_PORTB_PCR(16) = TD_K64_PCR_ALT3;
    TD_K64_PORTB_PCR(17) = TD_K64_PCR_ALT3;
    TD_K64_PORTC_PCR(3) = TD_K64_PCR_ALT3;
    TD_K64_PORTC_PCR(4) = TD_K64_PCR_ALT3;
    td_k64_uart(TD_K64_UART0);
    td_k64_uart(TD_K64_UART1);
    TD_NVIC_ISER(0) = 1u << TD_K64_UART0_IRQ;
    TD_NVIC_ISER(1) = 1u << (TD_K64_UART1_IRQ - 32);
    TD_SYST_RVR = TD_K64_CORE_HZ / 1000u - 1u;
    TD_SYST_CVR = 0;
    TD_SYST_CSR = 0x7u;
}

static void td_hal_put(int port, uint8_t byte)
{
    const uint32_t base = td_uart_base[port];
    if (!base) return;
    while (!(TD_K64_REG8(base, TD_K64_UART_S1) & TD_K64_S1_TDRE)) {}
    TD_K64_REG8(base, TD_K64_UART_D) = byte;
}

/* sleep until an interrupt; first take what the UARTs hold while the rings have room (the interrupt does
   the same; an emulator without interrupts, tinydrive/car/boards.py, relies on this) */
__attribute__((noinline)) void td_hal_idle(void)
{
    __asm__ volatile("cpsid i" ::: "memory");
    while (td_ring_room(TD_PC) && td_hal_ready(TD_PC)) td_ring_push(TD_PC, TD_K64_REG8(td_uart_base[TD_PC], TD_K64_UART_D));
    while (td_ring_room(TD_WORLD) && td_hal_ready(TD_WORLD))
        td_ring_push(TD_WORLD, TD_K64_REG8(td_uart_base[TD_WORLD], TD_K64_UART_D));
    if (td_rings_empty()) __asm__ volatile("wfi" ::: "memory");
    __asm__ volatile("cpsie i" ::: "memory");
}
