/* Cortex-M4F start-up for the STM32F4 (our own, no vendor files): the vector
 * table, .data copy, .bss clear, FPU enable, then main(). */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
extern int main(void);

void Reset_Handler(void);
void Default_Handler(void);

void Default_Handler(void)
{
    for (;;) {
    }
}

/* The 16 Cortex-M system vectors (no peripheral interrupt is used): the initial
 * stack pointer, then the handlers, as addresses. */
__attribute__((section(".isr_vector"), used)) static const uintptr_t vectors[16] = {
    (uintptr_t)&_estack,         (uintptr_t)Reset_Handler,   (uintptr_t)Default_Handler,
    (uintptr_t)Default_Handler,  (uintptr_t)Default_Handler, (uintptr_t)Default_Handler,
    (uintptr_t)Default_Handler,  0u, 0u, 0u, 0u,           (uintptr_t)Default_Handler,
    (uintptr_t)Default_Handler,  0u,                         (uintptr_t)Default_Handler,
    (uintptr_t)Default_Handler,
};

#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)

void Reset_Handler(void)
{
    /* CP10/CP11 full access: the FPU (fpv4-sp-d16) before any float instruction */
    SCB_CPACR |= (0xFu << 20);
    __asm volatile("dsb\n isb");
    uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;)
        *dst++ = *src++;
    for (uint32_t *dst = &_sbss; dst < &_ebss;)
        *dst++ = 0u;
    (void)main();
    for (;;) {
    }
}
