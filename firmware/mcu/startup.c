/* startup.c - reset and vectors for QEMU's mps2-an386 (Cortex-M4F): FPU on, .data copied,
 * .bss zeroed, main(), then semihosting SYS_EXIT. A fault prints FAULT and exits with an error. */
#include <stdint.h>

#include "mcu_io.h"

extern uint32_t _estack, _sidata, _sdata, _edata, _sbss, _ebss;
int main(void);

#define CPACR (*(volatile uint32_t *)0xE000ED88u)
#define CPACR_CP10_CP11_FULL (0xFu << 20)

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst;
    /* Before any floating-point instruction: full access to CP10/CP11 (the FPU). */
    CPACR |= CPACR_CP10_CP11_FULL;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    for (dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0u;
    }
    mcu_exit(main() != 0);
}

static void Fault_Handler(void)
{
    mcu_puts("\nFAULT\n");
    mcu_exit(1);
}

__attribute__((section(".isr_vector"), used)) void (*const twabr_vectors[16])(void) = {
    (void (*)(void))(&_estack), /* initial stack pointer */
    Reset_Handler,
    Fault_Handler, /* NMI */
    Fault_Handler, /* HardFault */
    Fault_Handler, /* MemManage */
    Fault_Handler, /* BusFault */
    Fault_Handler, /* UsageFault */
    0, 0, 0, 0,
    Fault_Handler, /* SVCall */
    Fault_Handler, /* DebugMon */
    0,
    Fault_Handler, /* PendSV */
    Fault_Handler, /* SysTick (its interrupt stays off) */
};
