/* tinydrive firmware harness: lines.bin -> the model -> logits.bin, through ARM semihosting.
   td_firmware.h, generated beside it (tinydrive/targets/firmware.py), names the model's entry point TD_RUN
   and the sizes TD_LINE, TD_STATES and TD_CHUNK. */
#include <stdint.h>
#include "td_firmware.h"

int TD_RUN(const uint8_t *line, int8_t *logits);
uint32_t td_stack_used(void);

#define TD_SYS_OPEN 0x01
#define TD_SYS_CLOSE 0x02
#define TD_SYS_WRITE 0x05
#define TD_SYS_READ 0x06
#define TD_SYS_EXIT 0x18
#define TD_SYS_EXIT_EXTENDED 0x20
#define TD_ADP_STOPPED_APPLICATION_EXIT 0x20026

static int td_semihost(int op, void *arg)
{
    register int r0 __asm__("r0") = op;
    register void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void td_exit(int status)
{
    uint32_t block[2] = {TD_ADP_STOPPED_APPLICATION_EXIT, (uint32_t)status};
    td_semihost(TD_SYS_EXIT_EXTENDED, block);
    for (;;) {}
}

static int td_open(const char *name, int len, int mode)
{
    uint32_t block[3] = {(uint32_t)name, (uint32_t)mode, (uint32_t)len};
    return td_semihost(TD_SYS_OPEN, block);
}

static uint8_t td_lines[TD_CHUNK * TD_LINE];
static int8_t td_logits[TD_CHUNK * TD_STATES];

int main(void)
{
    int in = td_open("lines.bin", 9, 1), out = td_open("logits.bin", 10, 5);  /* modes "rb", "wb" */
    if (in < 0 || out < 0) return 2;
    for (;;) {
        uint32_t block[3] = {(uint32_t)in, (uint32_t)td_lines, sizeof td_lines};
        int missing = td_semihost(TD_SYS_READ, block), n, i;
        n = (int)(sizeof td_lines - (uint32_t)missing) / TD_LINE;
        for (i = 0; i < n; ++i) {
            TD_RUN(td_lines + i * TD_LINE, td_logits + i * TD_STATES);
            TD_MARK("harness");
        }
        if (n > 0) {
            uint32_t wblock[3] = {(uint32_t)out, (uint32_t)td_logits, (uint32_t)(n * TD_STATES)};
            if (td_semihost(TD_SYS_WRITE, wblock) != 0) return 4;
        }
        if (n < TD_CHUNK) break;
    }
    {
        uint32_t c1 = (uint32_t)in, c2 = (uint32_t)out, used = td_stack_used(), c3;
        int stack = td_open("stack.bin", 9, 5);
        uint32_t sblock[3] = {(uint32_t)stack, (uint32_t)&used, 4};
        td_semihost(TD_SYS_CLOSE, &c1);
        td_semihost(TD_SYS_CLOSE, &c2);
        if (stack >= 0) {
            td_semihost(TD_SYS_WRITE, sblock);
            c3 = (uint32_t)stack;
            td_semihost(TD_SYS_CLOSE, &c3);
        }
    }
    return 0;
}
