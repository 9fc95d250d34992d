/* The vector runner on the STM32F4 (under QEMU): results over semihosting, the
 * largest mm_step in SysTick ticks.  Under QEMU -icount shift=S every
 * instruction advances the virtual clock by 2^S ns, and the SysTick runs on the
 * 168 MHz core clock; the calibration line (a loop of a known instruction
 * count) lets the host convert ticks into instructions exactly. */
#include <stdint.h>

#include "semihost.h"
#include "vectors.h"

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

/* 24-bit down-counter, extended by the caller's short intervals (< 2^24 ticks). */
static uint32_t ticks(void) { return (0x1000000u - SYST_CVR) & 0xFFFFFFu; }

static uint32_t last, total;
static uint32_t clock32(void)
{
    const uint32_t now = ticks();
    total += (now - last) & 0xFFFFFFu;
    last = now;
    return total;
}

static void put(const char *s)
{
    sh_puts(s);
    sh_puts("\n");
}

static char buf[64];
static void put_kv(const char *k, uint32_t v)
{
    char *p = buf;
    while (*k)
        *p++ = *k++;
    char tmp[12];
    int n = 0;
    do {
        tmp[n++] = (char)('0' + (int)(v % 10u));
        v /= 10u;
    } while (v);
    while (n)
        *p++ = tmp[--n];
    *p = '\0';
    put(buf);
}

/* exactly 2 n + 1 instructions (subs/bne per iteration, the final fall-through) */
static void spin(uint32_t n)
{
    __asm volatile("1: subs %0, %0, #1\n bne 1b" : "+r"(n) : : "cc");
}

int main(void)
{
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 0x5u; /* enable, core clock, no interrupt */
    last = ticks();
    uint32_t t0 = clock32();
    uint32_t t1 = clock32();
    const uint32_t overhead = t1 - t0;
    t0 = clock32();
    spin(10000u);
    t1 = clock32();
    put_kv("calib_overhead_ticks=", overhead);
    put_kv("calib_spin_ticks=", t1 - t0);
    put_kv("calib_spin_instructions=", 2u * 10000u + 1u);
    const int failed = run_vectors(put, clock32, overhead);
    sh_exit(failed == 0 ? 0 : 1);
    return 0;
}
