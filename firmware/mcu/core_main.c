/* core_main.c - the firmware core itself on the emulated Cortex-M4F (QEMU mps2-an386), driven by a
 * recorded script compiled in as const tables (twabr_mcu_script.c, written by
 * twabr_drake/hardware/mcu.py): host byte chunks arriving at given robot times, and sensor
 * samples. Its HAL prints what the core does over UART0, one line each:
 *   X <hex bytes>            bytes the core sent (twabr_hal_uart_write), after the sample
 *   T <sample> <T_r> <T_l> <ticks>   the torque applied after each sample (float bits, hex) and the
 *                            SysTick counts of receiving that sample's host chunks and sampling
 *   END <samples>
 * The same script through the host build (firmware_core.FirmwareCore) must print the same. */
#include <stdint.h>

#include "mcu_io.h"
#include "twabr_hal.h"
#include "twabr_robot.h"

typedef struct {
    uint32_t t_us;
    uint32_t offset;
    uint32_t len;
} twabr_mcu_chunk_t;

typedef struct {
    uint32_t t_us;
    int32_t enc_r, enc_l;
    int16_t acc[3];
    int16_t gyro[3];
    uint16_t faults;
} twabr_mcu_sample_t;

extern const uint8_t twabr_mcu_rx[];
extern const twabr_mcu_chunk_t twabr_mcu_chunks[];
extern const uint32_t twabr_mcu_n_chunks;
extern const twabr_mcu_sample_t twabr_mcu_samples[];
extern const uint32_t twabr_mcu_n_samples;
extern const twabr_robot_config_t twabr_mcu_config;

static const twabr_mcu_sample_t *current;
static uint8_t tx[1024];
static uint32_t tx_n;
static uint32_t now;
static float torque[2];

uint32_t twabr_hal_micros(void) { return now; }
uint32_t twabr_hal_cycles(void) { return 0u; } /* as the host shim: the frames stay comparable byte for byte */

void twabr_hal_read_encoders(int32_t *enc_r, int32_t *enc_l)
{
    *enc_r = current ? current->enc_r : 0;
    *enc_l = current ? current->enc_l : 0;
}

void twabr_hal_read_imu(int16_t acc[3], int16_t gyro[3])
{
    int i;
    for (i = 0; i < 3; i++) {
        acc[i] = current ? current->acc[i] : 0;
        gyro[i] = current ? current->gyro[i] : 0;
    }
}

void twabr_hal_set_torque(float t_r, float t_l)
{
    torque[0] = t_r;
    torque[1] = t_l;
}

/* The outputs of the other actuators (TWABR_ACTUATOR 1, 2) in the same report: the duty, the step rate. */
void twabr_hal_set_pwm(float duty_r, float duty_l)
{
    torque[0] = duty_r;
    torque[1] = duty_l;
}

void twabr_hal_set_step_rate(float rate_r, float rate_l)
{
    torque[0] = rate_r;
    torque[1] = rate_l;
}

size_t twabr_hal_uart_read(uint8_t *buf, size_t cap)
{
    (void)buf;
    (void)cap;
    return 0u; /* the script feeds twabr_robot_receive() directly, at its own times */
}

void twabr_hal_uart_write(const uint8_t *buf, size_t n)
{
    /* kept until the sample is measured, then printed */
    if (tx_n + n + 1u <= sizeof tx) {
        tx[tx_n++] = (uint8_t)n;
        while (n--) {
            tx[tx_n++] = *buf++;
        }
    }
}

static void flush_tx(void)
{
    uint32_t i = 0;
    while (i < tx_n) {
        uint32_t n = tx[i++];
        mcu_puts("X ");
        while (n--) {
            mcu_put_hex(&tx[i++], 1u);
        }
        mcu_putc('\n');
    }
    tx_n = 0;
}

uint16_t twabr_hal_faults(void) { return current ? current->faults : 0u; }

int main(void)
{
    uint32_t k, c = 0;
    mcu_uart_init();
    twabr_robot_init(&twabr_mcu_config);
    for (k = 0; k < twabr_mcu_n_samples; k++) {
        const twabr_mcu_sample_t *s = &twabr_mcu_samples[k];
        uint32_t t0, t1;
        mcu_systick_start();
        t0 = mcu_systick_now();
        for (; c < twabr_mcu_n_chunks && (int32_t)(twabr_mcu_chunks[c].t_us - s->t_us) <= 0; c++) {
            now = twabr_mcu_chunks[c].t_us;
            twabr_robot_receive(twabr_mcu_rx + twabr_mcu_chunks[c].offset, twabr_mcu_chunks[c].len, now);
        }
        current = s;
        now = s->t_us;
        twabr_robot_sample(now);
        t1 = mcu_systick_now();
        flush_tx();
        mcu_puts("T ");
        mcu_put_u32(k);
        mcu_putc(' ');
        mcu_put_hex(&torque[0], 4u);
        mcu_putc(' ');
        mcu_put_hex(&torque[1], 4u);
        mcu_putc(' ');
        mcu_put_u32(mcu_systick_elapsed(t0, t1));
        mcu_putc('\n');
    }
    mcu_puts("END ");
    mcu_put_u32(k);
    mcu_putc('\n');
    return 0;
}
