/* ARM semihosting (bkpt 0xAB): text out and exit, for the QEMU test runner. */
#include "semihost.h"

static int semihost_call(int op, const void *arg)
{
    register int r0 __asm("r0") = op;
    register const void *r1 __asm("r1") = arg;
    __asm volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void sh_puts(const char *s) { (void)semihost_call(0x04, s); } /* SYS_WRITE0 */

void sh_exit(int code)
{
    /* SYS_EXIT with ADP_Stopped_ApplicationExit (0x20026) and the code */
    static uint32_t block[2];
    block[0] = 0x20026u;
    block[1] = (uint32_t)code;
    (void)semihost_call(0x18, block);
    for (;;) {
    }
}
