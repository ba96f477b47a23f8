/* tinydrive firmware startup: vector table and reset handler (freestanding). */
#include <stdint.h>

extern uint32_t _td_data_load, _td_data_start, _td_data_end, _td_bss_start, _td_bss_end, _td_stack_top;
int main(void);
void td_exit(int status);

/* the top TD_STACK_PAINT bytes of the stack are painted at reset; td_stack_used() finds the high-water mark */
#define TD_STACK_PAINT 65536u
#define TD_PAINT 0xA5A5A5A5u

uint32_t td_stack_used(void)
{
    const uint32_t *p = (const uint32_t *)((uint8_t *)&_td_stack_top - TD_STACK_PAINT);
    while (p < &_td_stack_top && *p == TD_PAINT) ++p;
    return (uint32_t)((const uint8_t *)&_td_stack_top - (const uint8_t *)p);
}

#ifdef TD_BOARD_EARLY
void td_board_early(void); /* a real board's first steps after reset (its watchdog), before anything else */
#endif

void td_reset(void)
{
    uint32_t *src = &_td_data_load, *dst = &_td_data_start, *sp;
#ifdef TD_BOARD_EARLY
    td_board_early();
#endif
#ifdef TD_FPU
    /* grant full access to the FPU (CPACR CP10, CP11) before any floating-point instruction */
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20;
    __asm__ volatile("dsb" ::: "memory");
    __asm__ volatile("isb" ::: "memory");
#endif
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (dst = (uint32_t *)((uint8_t *)&_td_stack_top - TD_STACK_PAINT); dst < sp - 16; ) *dst++ = TD_PAINT;
    dst = &_td_data_start;
    while (dst < &_td_data_end) *dst++ = *src++;
    for (dst = &_td_bss_start; dst < &_td_bss_end; ) *dst++ = 0;
    td_exit(main());
}

/* the C library calls the compiler and CMSIS-NN may emit (no C library is linked) */
typedef __SIZE_TYPE__ td_size_t;
void *memcpy(void *dst, const void *src, td_size_t n)
{
    uint8_t *d = dst;
    const uint8_t *s = src;
    if ((((uint32_t)d | (uint32_t)s) & 3u) == 0) {
        for (; n >= 4; n -= 4, d += 4, s += 4) *(uint32_t *)d = *(const uint32_t *)s;
    }
    while (n--) *d++ = *s++;
    return dst;
}
void *memmove(void *dst, const void *src, td_size_t n)
{
    uint8_t *d = dst;
    const uint8_t *s = src;
    if (d <= s || d >= s + n) return memcpy(dst, src, n);
    while (n--) d[n] = s[n];
    return dst;
}
void *memset(void *dst, int value, td_size_t n)
{
    uint8_t *d = dst;
    while (n--) *d++ = (uint8_t)value;
    return dst;
}

/* any fault ends the run with a status the host reports */
void td_fault(void) { td_exit(3); }
/* the SysTick interrupt: a fault unless the firmware has a handler (the car's controller counts milliseconds) */
void td_systick(void) __attribute__((weak, alias("td_fault")));

__attribute__((section(".vectors"), used))
static const void *const td_vectors[16] = {
    &_td_stack_top, (const void *)td_reset, (const void *)td_fault, (const void *)td_fault,
    (const void *)td_fault, (const void *)td_fault, (const void *)td_fault, 0, 0, 0, 0,
    (const void *)td_fault, (const void *)td_fault, 0, (const void *)td_fault, (const void *)td_systick,
};
