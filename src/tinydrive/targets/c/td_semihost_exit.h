/* td_semihost_exit.h: td_exit by ARM semihosting (SYS_EXIT_EXTENDED, "Semihosting for AArch32 and AArch64",
   ARM IHI 0089; reason ADP_Stopped_ApplicationExit 0x20026), the only use of semihosting by the emulated
   car's firmwares: QEMU ends with the status (a fault ends the run with status 3). */
#ifndef TD_SEMIHOST_EXIT_H
#define TD_SEMIHOST_EXIT_H

#include <stdint.h>

#define TD_SYS_EXIT_EXTENDED 0x20
#define TD_ADP_STOPPED_APPLICATION_EXIT 0x20026

void td_exit(int status)
{
    uint32_t block[2] = {TD_ADP_STOPPED_APPLICATION_EXIT, (uint32_t)status};
    register int r0 __asm__("r0") = TD_SYS_EXIT_EXTENDED;
    register void *r1 __asm__("r1") = block;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    for (;;) {}
}

#endif /* TD_SEMIHOST_EXIT_H */
