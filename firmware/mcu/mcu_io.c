/* mcu_io.c - UART0 (CMSDK APB UART at 0x40004000), SysTick and semihosting for mps2-an386. */
#include "mcu_io.h"

#define UART0_BASE 0x40004000u
#define UART_DATA (*(volatile uint32_t *)(UART0_BASE + 0x000u))
#define UART_STATE (*(volatile uint32_t *)(UART0_BASE + 0x004u))
#define UART_CTRL (*(volatile uint32_t *)(UART0_BASE + 0x008u))
#define UART_BAUDDIV (*(volatile uint32_t *)(UART0_BASE + 0x010u))
#define UART_STATE_TX_FULL 1u
#define UART_CTRL_TX_EN 1u

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_ENABLE 1u
#define SYST_CLKSOURCE_CORE 4u
#define SYST_MASK 0x00FFFFFFu

#define SYS_EXIT 0x18u
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u
#define ADP_STOPPED_RUNTIME_ERROR 0x20023u

void mcu_uart_init(void)
{
    UART_BAUDDIV = 16u;
    UART_CTRL = UART_CTRL_TX_EN;
}

void mcu_putc(char c)
{
    while (UART_STATE & UART_STATE_TX_FULL) {
    }
    UART_DATA = (uint32_t)(unsigned char)c;
}

void mcu_puts(const char *s)
{
    while (*s) {
        mcu_putc(*s++);
    }
}

void mcu_put_u32(uint32_t v)
{
    char buf[11];
    int i = 0;
    do {
        buf[i++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    while (i) {
        mcu_putc(buf[--i]);
    }
}

void mcu_put_hex(const void *p, unsigned nbytes)
{
    static const char digits[] = "0123456789abcdef";
    const unsigned char *b = (const unsigned char *)p;
    while (nbytes--) {
        mcu_putc(digits[b[nbytes] >> 4]);
        mcu_putc(digits[b[nbytes] & 15u]);
    }
}

void mcu_systick_start(void)
{
    SYST_CSR = 0u;
    SYST_RVR = SYST_MASK;
    SYST_CVR = 0u;
    SYST_CSR = SYST_ENABLE | SYST_CLKSOURCE_CORE;
}

uint32_t mcu_systick_now(void)
{
    return SYST_CVR & SYST_MASK;
}

uint32_t mcu_systick_elapsed(uint32_t start, uint32_t end)
{
    return (start - end) & SYST_MASK;
}

void mcu_exit(int failed)
{
    register uint32_t r0 __asm__("r0") = SYS_EXIT;
    register uint32_t r1 __asm__("r1") = failed ? ADP_STOPPED_RUNTIME_ERROR : ADP_STOPPED_APPLICATION_EXIT;
    __asm__ volatile("bkpt 0xab" : : "r"(r0), "r"(r1) : "memory");
    for (;;) {
    }
}
