/* bench_main.c - runs a generated controller over a recorded sequence of sensor frames on the
 * emulated Cortex-M4F and prints, per control step, its SysTick count, torques and estimate
 * (exact bits, hex) over UART0. The frame table (twabr_mcu_frames.c) is written by
 * twabr_drake/hardware/mcu.py. Output lines:
 *   CAL <ticks of a 1,000,000-instruction loop>
 *   S <step> <ticks> <T_r> <T_l> <x_hat[0]> .. <x_hat[5]>
 *   END <steps>
 */
#include <stdint.h>

#include "mcu_io.h"
#include "twabr_controller.h"

extern const twabr_sensor_t twabr_mcu_frames[];
extern const uint32_t twabr_mcu_n_frames, twabr_mcu_n_calib, twabr_mcu_n_refs;
extern const double twabr_mcu_refs[][2];

static void put_real(twabr_real v)
{
    mcu_putc(' ');
    mcu_put_hex(&v, sizeof v);
}

/* 100000 x (8 NOPs, SUBS, BNE) = 1,000,000 instructions between two SysTick reads: how many
 * instructions one count is (40 under -icount shift=0 at the board's 25 MHz). */
static uint32_t calibrate_ticks(void)
{
    uint32_t t0, t1;
    uint32_t n = 100000u;
    t0 = mcu_systick_now();
    __asm__ volatile("1:\n\t.rept 8\n\tnop\n\t.endr\n\tsubs %0, %0, #1\n\tbne 1b" : "+r"(n) : : "cc", "memory");
    t1 = mcu_systick_now();
    return mcu_systick_elapsed(t0, t1);
}

int main(void)
{
    uint32_t i, step = 0;
    mcu_uart_init();
    mcu_systick_start();
    mcu_puts("CAL ");
    mcu_put_u32(calibrate_ticks());
    mcu_putc('\n');
    twabr_controller_init();
    for (i = 0; i < twabr_mcu_n_calib && i < twabr_mcu_n_frames; i++) {
        twabr_controller_calibrate(&twabr_mcu_frames[i]);
    }
    twabr_controller_arm();
    twabr_controller_set_reference((twabr_real)twabr_mcu_refs[0][0], (twabr_real)twabr_mcu_refs[0][1]);
    for (; i < twabr_mcu_n_frames; i++, step++) {
        twabr_real torque[2] = {0, 0};
        const twabr_real *x_hat;
        uint32_t t0, t1;
        int k;
        if (twabr_mcu_n_refs > 1u) {
            twabr_controller_set_reference((twabr_real)twabr_mcu_refs[step][0], (twabr_real)twabr_mcu_refs[step][1]);
        }
        mcu_systick_start();
        t0 = mcu_systick_now();
        twabr_controller_step(&twabr_mcu_frames[i], torque);
        t1 = mcu_systick_now();
        x_hat = twabr_controller_estimate();
        mcu_puts("S ");
        mcu_put_u32(step);
        mcu_putc(' ');
        mcu_put_u32(mcu_systick_elapsed(t0, t1));
        put_real(torque[0]);
        put_real(torque[1]);
        for (k = 0; k < 6; k++) {
            put_real(x_hat[k]);
        }
        mcu_putc('\n');
    }
    mcu_puts("END ");
    mcu_put_u32(step);
    mcu_putc('\n');
    return 0;
}
