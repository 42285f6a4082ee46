/* twabr_hal.h - the hardware interface the firmware core needs (implement it per board).
 *
 * The core (twabr_link.c, twabr_robot.c) calls only these functions. None of them may
 * block for long: the core is polled from the main loop (twabr_robot_step) or from a
 * timer (twabr_robot_sample). Units: seconds never appear here; time is microseconds of a
 * free-running 32-bit clock that may wrap; torques are N m at the wheel.
 *
 * The wheels' output is the one of the robot's actuator (the build's TWABR_ACTUATOR,
 * twabr_robot.h): implement that one function only, the core calls no other.
 *   TWABR_ACTUATOR_TORQUE (default)  twabr_hal_set_torque    N m
 *   TWABR_ACTUATOR_DC_MOTOR          twabr_hal_set_pwm       duty in [-1, 1] = V / V_max
 *   TWABR_ACTUATOR_STEPPER           twabr_hal_set_step_rate microsteps/s
 */
#ifndef TWABR_HAL_H
#define TWABR_HAL_H

#include <stdint.h>
#include <string.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Microseconds of a free-running clock (wraps at 2^32). */
uint32_t twabr_hal_micros(void);

/* A free-running CPU cycle counter (DWT->CYCCNT, ESP.getCycleCount()); 0 if there is none.
 * Only used for TELEMETRY's step_cycles. */
uint32_t twabr_hal_cycles(void);

/* Wheel encoder counts, growing when the wheel rolls forward (counts_per_rev per turn). */
void twabr_hal_read_encoders(int32_t *enc_r, int32_t *enc_l);

/* Raw IMU: accelerometer at 8192 LSB/g (+-4 g), gyro at 32.8 LSB/(deg/s) (+-1000 deg/s),
 * body axes x forward, y left (along the axle), z up; index 0, 1, 2 = x, y, z. */
void twabr_hal_read_imu(int16_t acc[3], int16_t gyro[3]);

/* Drive the wheels: T_r, T_l in N m, already clipped to the torque limit by the core;
 * (0, 0) means no torque (steppers: hold or free-wheel as the board decides). Called after
 * every event that may change the torque, and at every sample. */
void twabr_hal_set_torque(float t_r, float t_l);

/* TWABR_ACTUATOR_DC_MOTOR: drive the motors at PWM duty cycles in [-1, 1] (the sign is the
 * direction, forward positive), duty = V / V_max of the core's voltage command, already clipped
 * to +-V_max; (0, 0) when disarmed. Called as often as twabr_hal_set_torque would be. */
void twabr_hal_set_pwm(float duty_r, float duty_l);

/* TWABR_ACTUATOR_STEPPER: issue steps at these rates, microsteps/s (the sign is the direction,
 * forward positive), already within +-max_step_rate. The core integrates the wheel acceleration
 * command (rad/s^2, clipped to +-max_acceleration) into the rate at every call: the rate ramps
 * between control periods, so call-to-call steps are small; set the step timer's period to
 * 1 / |rate| (no steps below a rate of, say, 1/s). Disarmed, the core ramps the rate down to 0 at
 * max_acceleration (a stepper stopped at once would lose steps) and holds it there. */
void twabr_hal_set_step_rate(float rate_r, float rate_l);

/* Non-blocking UART input: copy up to cap received bytes into buf, return how many (0: none). */
size_t twabr_hal_uart_read(uint8_t *buf, size_t cap);

/* UART output of n bytes (at most 60 per call: one encoded frame and its delimiter). It may
 * drop bytes when its buffer is full, as a UART would; it must not block for long. */
void twabr_hal_uart_write(const uint8_t *buf, size_t n);

/* Faults the hardware itself detects, as protocol flag bits (TWABR_FLAG_FELL from a tilt switch,
 * TWABR_FLAG_WATCHDOG from a hardware watchdog, TWABR_FLAG_STEPS_LOST from a stepper driver);
 * 0 if none. The core ORs them into its own judgement. */
uint16_t twabr_hal_faults(void);

#ifdef __cplusplus
}
#endif

#endif /* TWABR_HAL_H */
