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

/* Weak, so that an application provides the USART1 interrupt (IRQ 37). */
void USART1_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));

/* The 16 Cortex-M system vectors and the STM32F4 peripheral interrupts up to
 * USART1 (IRQ 37), as addresses; the initial stack pointer first. */
#define IRQ_USART1 37
__attribute__((section(".isr_vector"), used)) static const uintptr_t vectors[16 + IRQ_USART1 + 1] = {
    [0] = (uintptr_t)&_estack,
    [1] = (uintptr_t)Reset_Handler,
    [2] = (uintptr_t)Default_Handler,  /* NMI */
    [3] = (uintptr_t)Default_Handler,  /* HardFault */
    [4] = (uintptr_t)Default_Handler,  /* MemManage */
    [5] = (uintptr_t)Default_Handler,  /* BusFault */
    [6] = (uintptr_t)Default_Handler,  /* UsageFault */
    [11] = (uintptr_t)Default_Handler, /* SVCall */
    [12] = (uintptr_t)Default_Handler, /* DebugMon */
    [14] = (uintptr_t)Default_Handler, /* PendSV */
    [15] = (uintptr_t)Default_Handler, /* SysTick */
    [16 + IRQ_USART1] = (uintptr_t)USART1_IRQHandler,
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
