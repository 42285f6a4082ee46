/* mcu_io.h - UART0, SysTick and semihosting on QEMU's mps2-an386 (Cortex-M4F). */
#ifndef TWABR_MCU_IO_H
#define TWABR_MCU_IO_H

#include <stdint.h>

void mcu_uart_init(void);
void mcu_putc(char c);
void mcu_puts(const char *s);
void mcu_put_u32(uint32_t v);                       /* decimal */
void mcu_put_hex(const void *p, unsigned nbytes);   /* little-endian value, most significant digit first */

void mcu_systick_start(void);                       /* 24-bit, core clock, free running */
uint32_t mcu_systick_now(void);                     /* counts down */
uint32_t mcu_systick_elapsed(uint32_t start, uint32_t end);

void mcu_exit(int failed);                          /* semihosting SYS_EXIT (0x18): ends QEMU */

#endif
