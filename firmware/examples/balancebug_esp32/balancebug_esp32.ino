// balancebug_esp32.ino - the BalanceBug (ESP32, two A4988 stepper drivers, MPU-6050) on the
// TWABR firmware core: host mode (twabr run) and, built with a generated controller, onboard mode.
//
// NOT compiled for an ESP32 here (no Xtensa toolchain on the project's machines): see README.md
// in this folder for what was checked (a host build against stub headers) and what was not.
//
// Wiring (change the pins below): A4988 right STEP 25 / DIR 26, left STEP 32 / DIR 33, both
// ENABLE (active low) 27, MS1..MS3 high (1/16 steps: 3200 steps per turn); MPU-6050 on I2C
// SDA 21 / SCL 22 at 0x68; the host on the USB serial port at 115200 baud.
//
// Files this sketch needs in its folder (README.md): twabr_hal.h, twabr_link.h, twabr_link.c,
// twabr_robot.h, twabr_robot.c from firmware/, and for onboard mode twabr_controller.h and
// twabr_controller.c from `twabr codegen` plus -DTWABR_WITH_CONTROLLER=1 (build_opt.h).
//
// Two builds (build_opt.h; README.md):
// - -DTWABR_ACTUATOR=2 (TWABR_ACTUATOR_STEPPER), for models/balancebug_stepper.yaml: the command is
//   the wheel acceleration (rad/s^2); the core clips it at max_acceleration, integrates it into the
//   step rate (microsteps/s, within max_step_rate) and gives it to twabr_hal_set_step_rate, which
//   hands it to the step timer as it is: the A4988s take the rate the design model assumes.
// - no TWABR_ACTUATOR (torque), for models/balancebug.yaml: the command is a torque, turned into
//   wheel speed here through an effective inertia (an approximation, WHEEL_INERTIA below).

#include <Arduino.h>
#include <Wire.h>

extern "C" {
#include "twabr_hal.h"
#include "twabr_robot.h"
}

// ------------------------------------------------------------------ the robot's numbers
// From models/balancebug.yaml (replace with your robot file's values).
static const float TORQUE_LIMIT = 0.4f;          // N m per wheel (torque_limit)
static const uint32_t SENSOR_PERIOD_US = 5000;   // 200 Hz: two SENSOR frames per 10 ms control period
static const int32_t STEPS_PER_REV = 3200;       // 200 full steps x 1/16 microsteps = counts_per_rev
// Steppers take speed, not torque: the commanded torque is integrated into wheel speed through
// an effective inertia per wheel, J = (M + 2 m) r^2 / 2 + Jwa + Jra = 7.7e-4 kg m^2 for the
// BalanceBug's estimates. An approximation: tune it on the robot (README.md).
static const float WHEEL_INERTIA = 7.7e-4f;      // kg m^2
static const float MAX_WHEEL_SPEED = 25.0f;      // rad/s (12,700 steps/s, under the 40 kHz step timer's reach)
// From models/balancebug_stepper.yaml (the stepper build): the core's limits.
static const float MAX_ACCELERATION = 400.0f;    // rad/s^2 (actuator: max_acceleration)
static const float MAX_STEP_RATE = 20000.0f;     // microsteps/s (actuator: max_step_rate; the timer issues 40 kHz)

// ------------------------------------------------------------------ pins
static const int PIN_STEP_R = 25, PIN_DIR_R = 26, PIN_STEP_L = 32, PIN_DIR_L = 33, PIN_ENABLE = 27;
static const uint8_t MPU_ADDR = 0x68;
// The MPU-6050's axes in body axes (x forward, y left along the axle, z up). This mapping is
// for a board mounted with its x forward and z up; change the signs/indices for yours.
static const int8_t AXIS[3] = {0, 1, 2};
static const int8_t SIGN[3] = {1, 1, 1};

// ------------------------------------------------------------------ step generation (timer ISR)
static const uint32_t STEP_TIMER_HZ = 40000;
static hw_timer_t *step_timer = NULL;
static portMUX_TYPE step_mux = portMUX_INITIALIZER_UNLOCKED;
static volatile int32_t step_count[2] = {0, 0};   // the "encoders": steps issued, forward positive
static volatile uint32_t phase_inc[2] = {0, 0};   // per timer tick, 2^32 = one step
static volatile int8_t step_dir[2] = {1, 1};
static uint32_t phase[2] = {0, 0};
#if TWABR_ACTUATOR != TWABR_ACTUATOR_STEPPER
static float wheel_speed[2] = {0.0f, 0.0f};       // rad/s
static float torque_cmd[2] = {0.0f, 0.0f};        // N m, from twabr_hal_set_torque (torque build)
#endif
static uint32_t last_integration_us = 0;

static void IRAM_ATTR on_step_timer()
{
    static const int step_pin[2] = {PIN_STEP_R, PIN_STEP_L};
    portENTER_CRITICAL_ISR(&step_mux);
    for (int w = 0; w < 2; w++) {
        uint32_t before = phase[w];
        phase[w] += phase_inc[w];
        if (phase[w] < before) {                  // wrapped: one step
            digitalWrite(step_pin[w], HIGH);
            step_count[w] += step_dir[w];
        } else {
            digitalWrite(step_pin[w], LOW);
        }
    }
    portEXIT_CRITICAL_ISR(&step_mux);
}

// A signed step rate (steps/s, forward positive) per wheel to the ISR: DIR, then the phase increment.
static void set_step_rates(const float steps_per_s_signed[2])
{
    for (int w = 0; w < 2; w++) {
        float steps_per_s = fabsf(steps_per_s_signed[w]);
        int8_t dir = steps_per_s_signed[w] >= 0.0f ? 1 : -1;
        uint32_t inc = (uint32_t)(steps_per_s / STEP_TIMER_HZ * 4294967296.0f);
        portENTER_CRITICAL(&step_mux);
        // DIR first (the ISR's next step is at least one 25 us tick later: the A4988's 200 ns setup).
        // The left motor is mirrored on the chassis: forward is the other direction for it.
        if (w == 0) {
            digitalWrite(PIN_DIR_R, dir > 0 ? HIGH : LOW);
        } else {
            digitalWrite(PIN_DIR_L, dir > 0 ? LOW : HIGH);
        }
        phase_inc[w] = inc;
        step_dir[w] = dir;
        portEXIT_CRITICAL(&step_mux);
    }
}

#if TWABR_ACTUATOR != TWABR_ACTUATOR_STEPPER
// Torque build: torque -> wheel speed (integrated here, in the main loop) -> step rate for the ISR.
static void integrate_wheels(bool armed)
{
    uint32_t now = micros();
    float dt = (float)(now - last_integration_us) * 1e-6f;
    float rates[2];
    last_integration_us = now;
    if (dt > 0.02f) {
        dt = 0.02f;                               // a stalled loop must not make a speed jump
    }
    digitalWrite(PIN_ENABLE, armed ? LOW : HIGH); // disarmed: drivers off, wheels free
    for (int w = 0; w < 2; w++) {
        if (!armed) {
            wheel_speed[w] = 0.0f;
        } else {
            wheel_speed[w] += torque_cmd[w] / WHEEL_INERTIA * dt;
            wheel_speed[w] = constrain(wheel_speed[w], -MAX_WHEEL_SPEED, MAX_WHEEL_SPEED);
        }
        rates[w] = wheel_speed[w] * STEPS_PER_REV / (2.0f * (float)PI);
    }
    set_step_rates(rates);
}
#endif

// ------------------------------------------------------------------ the HAL (twabr_hal.h)
extern "C" uint32_t twabr_hal_micros(void) { return micros(); }

extern "C" uint32_t twabr_hal_cycles(void) { return ESP.getCycleCount(); }

extern "C" void twabr_hal_read_encoders(int32_t *enc_r, int32_t *enc_l)
{
    portENTER_CRITICAL(&step_mux);
    *enc_r = step_count[0];
    *enc_l = step_count[1];
    portEXIT_CRITICAL(&step_mux);
}

extern "C" void twabr_hal_read_imu(int16_t acc[3], int16_t gyro[3])
{
    uint8_t raw[14];
    Wire.beginTransmission(MPU_ADDR);
    Wire.write(0x3B);                             // ACCEL_XOUT_H
    Wire.endTransmission(false);
    size_t n = Wire.requestFrom(MPU_ADDR, (uint8_t)14);
    for (size_t i = 0; i < 14; i++) {
        raw[i] = i < n ? (uint8_t)Wire.read() : 0;
    }
    int16_t a[3], g[3];
    for (int i = 0; i < 3; i++) {
        a[i] = (int16_t)((raw[2 * i] << 8) | raw[2 * i + 1]);
        g[i] = (int16_t)((raw[8 + 2 * i] << 8) | raw[9 + 2 * i]);
    }
    for (int i = 0; i < 3; i++) {
        acc[i] = (int16_t)(SIGN[i] * a[AXIS[i]]);
        gyro[i] = (int16_t)(SIGN[i] * g[AXIS[i]]);
    }
}

#if TWABR_ACTUATOR == TWABR_ACTUATOR_STEPPER
// The stepper build: the core's step rate (microsteps/s, ramped by it at every twabr_robot_step, within
// MAX_STEP_RATE) straight to the step timer; the drivers on while armed or still stopping (the core ramps
// the rate down at MAX_ACCELERATION after a DISARM), off once the rate is 0 and the robot disarmed.
extern "C" void twabr_hal_set_step_rate(float rate_r, float rate_l)
{
    const float rates[2] = {rate_r, rate_l};
    bool moving = rate_r != 0.0f || rate_l != 0.0f;
    digitalWrite(PIN_ENABLE, (moving || (twabr_robot_flags() & TWABR_FLAG_ARMED)) ? LOW : HIGH);
    set_step_rates(rates);
}
#else
extern "C" void twabr_hal_set_torque(float t_r, float t_l)
{
    torque_cmd[0] = t_r;
    torque_cmd[1] = t_l;
}
#endif

extern "C" size_t twabr_hal_uart_read(uint8_t *buf, size_t cap)
{
    size_t n = 0;
    while (n < cap && Serial.available() > 0) {
        buf[n++] = (uint8_t)Serial.read();
    }
    return n;
}

extern "C" void twabr_hal_uart_write(const uint8_t *buf, size_t n)
{
    if ((size_t)Serial.availableForWrite() >= n) {
        Serial.write(buf, n);                     // else dropped: the host counts the gap
    }
}

extern "C" uint16_t twabr_hal_faults(void) { return 0; } // no tilt switch, no step-loss detection

// ------------------------------------------------------------------ Arduino
static void mpu_write(uint8_t reg, uint8_t value)
{
    Wire.beginTransmission(MPU_ADDR);
    Wire.write(reg);
    Wire.write(value);
    Wire.endTransmission();
}

void setup()
{
    Serial.begin(115200);
    pinMode(PIN_STEP_R, OUTPUT);
    pinMode(PIN_DIR_R, OUTPUT);
    pinMode(PIN_STEP_L, OUTPUT);
    pinMode(PIN_DIR_L, OUTPUT);
    pinMode(PIN_ENABLE, OUTPUT);
    digitalWrite(PIN_ENABLE, HIGH);               // drivers off until armed
    Wire.begin(21, 22, 400000);
    mpu_write(0x6B, 0x00);                        // PWR_MGMT_1: wake up
    mpu_write(0x1A, 0x03);                        // CONFIG: DLPF 44 Hz
    mpu_write(0x1B, 0x10);                        // GYRO_CONFIG: +-1000 deg/s (32.8 LSB/(deg/s))
    mpu_write(0x1C, 0x08);                        // ACCEL_CONFIG: +-4 g (8192 LSB/g)

#if defined(ESP_ARDUINO_VERSION_MAJOR) && ESP_ARDUINO_VERSION_MAJOR >= 3
    step_timer = timerBegin(1000000);             // 1 MHz timer clock
    timerAttachInterrupt(step_timer, &on_step_timer);
    timerAlarm(step_timer, 1000000 / STEP_TIMER_HZ, true, 0);
#else
    step_timer = timerBegin(0, 80, true);         // 80 MHz / 80 = 1 MHz
    timerAttachInterrupt(step_timer, &on_step_timer, true);
    timerAlarmWrite(step_timer, 1000000 / STEP_TIMER_HZ, true);
    timerAlarmEnable(step_timer);
#endif

    twabr_robot_config_t cfg;
    twabr_robot_default_config(&cfg);
    cfg.sensor_period_us = SENSOR_PERIOD_US;
    cfg.samples_per_control = 2;                  // TWABR_TS = 10 ms = 2 x 5 ms
    cfg.calib_samples = 100;                      // 0.5 s at 200 Hz
    cfg.torque_limit = TORQUE_LIMIT;
    cfg.max_acceleration = MAX_ACCELERATION;      // the stepper build's limits (unused by the torque build)
    cfg.max_step_rate = MAX_STEP_RATE;
    cfg.microsteps_per_rev = (uint32_t)STEPS_PER_REV;
    last_integration_us = micros();
    twabr_robot_init(&cfg);
}

void loop()
{
    twabr_robot_step(twabr_hal_micros());         // UART in, watchdog, a sample when due, the command out
#if TWABR_ACTUATOR != TWABR_ACTUATOR_STEPPER
    integrate_wheels((twabr_robot_flags() & TWABR_FLAG_ARMED) != 0);
#endif
}
