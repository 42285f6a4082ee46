/* twabr_shim.c - the HAL of a host build (a shared library for tests and the emulator).
 *
 * Sensors, faults and the clock are set from outside (Python through ctypes); UART output is
 * collected in a buffer that shim_take_tx() empties; UART input for twabr_robot_step() comes from
 * shim_rx_push(). Every host frame the core accepts is recorded for shim_receive(). Not firmware:
 * nothing here runs on a robot. */
#include <stdint.h>
#include <string.h>

#include "twabr_hal.h"
#include "twabr_robot.h"

#define TX_CAP 16384u
#define RX_CAP 16384u
#define LOG_CAP 512u

static struct {
    uint8_t tx[TX_CAP];
    size_t tx_n;
    uint32_t tx_dropped;
    uint8_t rx[RX_CAP];
    size_t rx_head, rx_n;
    int32_t enc[2];
    int16_t acc[3], gyro[3];
    uint16_t faults;
    uint32_t cycles, cycles_per_call;
    float torque[2];
    uint32_t torque_calls;
    float duty[2];       /* TWABR_ACTUATOR_DC_MOTOR: the HAL's PWM duty */
    float step_rate[2];  /* TWABR_ACTUATOR_STEPPER: the HAL's step rate, microsteps/s */
    twabr_frame_t log[LOG_CAP];
    int log_n;
} S;

/* The actuator's limits for the next shim_init (TWABR_ACTUATOR is the build's). */
static struct {
    float v_max, max_acceleration, max_step_rate;
    uint32_t microsteps_per_rev;
    uint16_t info_every;
} A;

/* ---------------------------------------------------------------- the HAL */
uint32_t twabr_hal_micros(void) { return 0u; } /* the shim's callers pass now_us themselves */

uint32_t twabr_hal_cycles(void)
{
    S.cycles += S.cycles_per_call;
    return S.cycles;
}

void twabr_hal_read_encoders(int32_t *enc_r, int32_t *enc_l)
{
    *enc_r = S.enc[0];
    *enc_l = S.enc[1];
}

void twabr_hal_read_imu(int16_t acc[3], int16_t gyro[3])
{
    memcpy(acc, S.acc, sizeof S.acc);
    memcpy(gyro, S.gyro, sizeof S.gyro);
}

void twabr_hal_set_torque(float t_r, float t_l)
{
    S.torque[0] = t_r;
    S.torque[1] = t_l;
    S.torque_calls++;
}

void twabr_hal_set_pwm(float duty_r, float duty_l)
{
    S.duty[0] = duty_r;
    S.duty[1] = duty_l;
    S.torque_calls++;
}

void twabr_hal_set_step_rate(float rate_r, float rate_l)
{
    S.step_rate[0] = rate_r;
    S.step_rate[1] = rate_l;
    S.torque_calls++;
}

size_t twabr_hal_uart_read(uint8_t *buf, size_t cap)
{
    size_t n = S.rx_n - S.rx_head;
    if (n > cap) {
        n = cap;
    }
    memcpy(buf, S.rx + S.rx_head, n);
    S.rx_head += n;
    if (S.rx_head == S.rx_n) {
        S.rx_head = S.rx_n = 0;
    }
    return n;
}

void twabr_hal_uart_write(const uint8_t *buf, size_t n)
{
    if (S.tx_n + n > TX_CAP) {
        S.tx_dropped += (uint32_t)n; /* nobody read the UART: lost, as on a real one */
        return;
    }
    memcpy(S.tx + S.tx_n, buf, n);
    S.tx_n += n;
}

uint16_t twabr_hal_faults(void) { return S.faults; }

/* ---------------------------------------------------------------- for ctypes */
static void record(const twabr_frame_t *f)
{
    if (S.log_n < (int)LOG_CAP) {
        S.log[S.log_n++] = *f;
    }
}

int shim_has_controller(void) { return TWABR_WITH_CONTROLLER; }
int shim_actuator(void) { return TWABR_ACTUATOR; }

void shim_configure_info(uint16_t info_every) { A.info_every = info_every; }

void shim_configure_actuator(float v_max, float max_acceleration, float max_step_rate, uint32_t microsteps_per_rev)
{
    A.v_max = v_max;
    A.max_acceleration = max_acceleration;
    A.max_step_rate = max_step_rate;
    A.microsteps_per_rev = microsteps_per_rev;
}

void shim_init(uint32_t sensor_period_us, uint16_t samples_per_control, uint16_t calib_samples, uint32_t watchdog_us,
               uint32_t session_us, float torque_limit, float fell_angle, uint16_t fell_samples,
               uint32_t hold_timeout_us)
{
    twabr_robot_config_t cfg;
    memset(&S, 0, sizeof S);
    twabr_robot_default_config(&cfg);
    cfg.sensor_period_us = sensor_period_us;
    cfg.samples_per_control = samples_per_control;
    cfg.calib_samples = calib_samples;
    cfg.watchdog_us = watchdog_us;
    cfg.session_us = session_us;
    cfg.torque_limit = torque_limit;
    cfg.fell_angle = fell_angle;
    cfg.fell_samples = fell_samples;
    cfg.hold_timeout_us = hold_timeout_us;
    cfg.v_max = A.v_max;
    cfg.max_acceleration = A.max_acceleration;
    cfg.max_step_rate = A.max_step_rate;
    cfg.microsteps_per_rev = A.microsteps_per_rev;
    cfg.info_every = A.info_every;
    twabr_robot_init(&cfg);
    twabr_robot_set_frame_hook(record);
}

void shim_new_connection(void) { twabr_robot_new_connection(); }

/* Feed host bytes at now_us; the accepted frames' type, seq and version go to the arrays. */
int shim_receive(const uint8_t *data, size_t n, uint32_t now_us, uint8_t *types, uint16_t *seqs, uint8_t *versions,
                 int cap)
{
    int i, count;
    S.log_n = 0;
    twabr_robot_receive(data, n, now_us);
    count = S.log_n < cap ? S.log_n : cap;
    for (i = 0; i < count; i++) {
        types[i] = S.log[i].type;
        seqs[i] = S.log[i].seq;
        versions[i] = S.log[i].version;
    }
    return count;
}

size_t shim_rx_push(const uint8_t *data, size_t n)
{
    if (n > RX_CAP - S.rx_n) {
        n = RX_CAP - S.rx_n;
    }
    memcpy(S.rx + S.rx_n, data, n);
    S.rx_n += n;
    return n;
}

void shim_step(uint32_t now_us) { twabr_robot_step(now_us); }
void shim_update(uint32_t now_us) { twabr_robot_update(now_us); }
void shim_sample(uint32_t now_us) { twabr_robot_sample(now_us); }
void shim_sync(uint32_t t_us) { twabr_robot_send_sync(t_us); }

size_t shim_take_tx(uint8_t *out, size_t cap)
{
    size_t n = S.tx_n < cap ? S.tx_n : cap;
    memcpy(out, S.tx, n);
    memmove(S.tx, S.tx + n, S.tx_n - n);
    S.tx_n -= n;
    return n;
}

void shim_set_sensors(int32_t enc_r, int32_t enc_l, int16_t ax, int16_t ay, int16_t az, int16_t gx, int16_t gy,
                      int16_t gz)
{
    S.enc[0] = enc_r;
    S.enc[1] = enc_l;
    S.acc[0] = ax;
    S.acc[1] = ay;
    S.acc[2] = az;
    S.gyro[0] = gx;
    S.gyro[1] = gy;
    S.gyro[2] = gz;
}

void shim_set_faults(uint16_t faults) { S.faults = faults; }
void shim_set_cycles_per_call(uint32_t c) { S.cycles_per_call = c; }

void shim_hal_torque(float out[2])
{
    out[0] = S.torque[0];
    out[1] = S.torque[1];
}

void shim_core_torque(float out[2]) { twabr_robot_torque(out); }
void shim_core_step_rate(float out[2]) { twabr_robot_step_rate(out); }
float shim_command_limit(void) { return twabr_robot_command_limit(); }

void shim_hal_duty(float out[2])
{
    out[0] = S.duty[0];
    out[1] = S.duty[1];
}

void shim_hal_step_rate(float out[2])
{
    out[0] = S.step_rate[0];
    out[1] = S.step_rate[1];
}
uint16_t shim_flags(void) { return twabr_robot_flags(); }
uint8_t shim_version(void) { return twabr_robot_version(); }

void shim_stats(uint32_t out[6])
{
    const twabr_link_stats_t *s = twabr_robot_link_stats();
    out[0] = s->frames;
    out[1] = s->crc_errors;
    out[2] = s->malformed;
    out[3] = s->oversized;
    out[4] = s->replayed;
    out[5] = S.tx_dropped;
}
