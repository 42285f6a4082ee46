/* twabr_robot.h - the robot side of the TWABR link (docs/protocol.md, versions 1 and 2).
 *
 * One robot per firmware (static state inside twabr_robot.c). Drive it from the main loop:
 *
 *     twabr_robot_config_t cfg;
 *     twabr_robot_default_config(&cfg);
 *     cfg.sensor_period_us = 5000;  cfg.torque_limit = 0.25f;  // ... the robot's numbers
 *     twabr_robot_init(&cfg);
 *     for (;;) twabr_robot_step(twabr_hal_micros());
 *
 * or, with a sampling timer, call twabr_robot_receive() / twabr_robot_update() from the loop
 * and twabr_robot_sample() from the timer (not re-entrantly: the core has no locks).
 *
 * Modes: host mode (stream SENSOR, apply the host's TORQUE) and, when built with
 * TWABR_WITH_CONTROLLER=1 and a generated twabr_controller.h/.c on the include path,
 * onboard mode (ARM with mode 1: the generated controller runs every samples_per_control
 * samples, the host sends REFERENCE and receives TELEMETRY).
 */
#ifndef TWABR_ROBOT_H
#define TWABR_ROBOT_H

#include <stdint.h>
#include <string.h>

#include "twabr_link.h"

#ifdef __cplusplus
extern "C" {
#endif

#ifndef TWABR_WITH_CONTROLLER
#define TWABR_WITH_CONTROLLER 0
#endif
/* The robot's actuator (twabr_hal.h: which output the HAL implements). A build with a generated
 * controller must match its TWABR_CONTROLLER_ACTUATOR (a compile error otherwise). */
#ifndef TWABR_ACTUATOR
#define TWABR_ACTUATOR TWABR_ACTUATOR_TORQUE
#endif
#if TWABR_ACTUATOR != TWABR_ACTUATOR_TORQUE && TWABR_ACTUATOR != TWABR_ACTUATOR_DC_MOTOR && \
    TWABR_ACTUATOR != TWABR_ACTUATOR_STEPPER
#error "TWABR_ACTUATOR must be TWABR_ACTUATOR_TORQUE (0), TWABR_ACTUATOR_DC_MOTOR (1) or TWABR_ACTUATOR_STEPPER (2)"
#endif
#ifndef TWABR_CALIB_MAX
#define TWABR_CALIB_MAX 256 /* samples kept for onboard calibration (0.5 s at up to 512 Hz) */
#endif

typedef struct {
    uint32_t sensor_period_us;   /* SENSOR period in twabr_robot_step; 0: the application calls twabr_robot_sample() */
    uint16_t samples_per_control; /* onboard: the controller runs every n-th sample (TWABR_TS / sensor period) */
    uint16_t calib_samples;      /* onboard: the last n samples before ARM calibrate the controller (0.5 s) */
    uint32_t watchdog_us;        /* armed, no accepted host frame for this long: HOLD (built with a controller),
                                  * else zero torque, WATCHDOG, disarm */
    uint32_t hold_timeout_us;    /* holding for this long: zero torque, WATCHDOG, disarm (0: hold until a fall,
                                  * a DISARM or a sensor fault) */
    uint32_t session_us;         /* disarmed, no valid host frame for this long: a new session (0: never) */
    float torque_limit;          /* N m, |T| is clipped to it (TWABR_ACTUATOR_TORQUE) */
    float fell_angle;            /* rad: |atan2(-acc_x, acc_z)| beyond it ... */
    uint16_t fell_samples;       /* ... for this many samples in a row latches FELL (0: off) */
    /* TWABR_ACTUATOR_DC_MOTOR: the command is a voltage, |V| clipped to v_max, the HAL given V / v_max */
    float v_max;                 /* V, the battery */
    /* TWABR_ACTUATOR_STEPPER: the command is the wheel acceleration relative to the body, clipped to
     * max_acceleration, integrated to the step rate given to the HAL, clipped to max_step_rate */
    float max_acceleration;      /* rad/s^2 */
    float max_step_rate;         /* microsteps/s */
    uint32_t microsteps_per_rev; /* steps_per_rev x microsteps: microsteps per wheel turn */
    uint16_t info_every;         /* v2: INFO when the host first speaks v2, then, disarmed, before every n-th
                                  * SENSOR frame (a lost one is resent; 0: never, a firmware from before INFO) */
} twabr_robot_config_t;

/* 200 Hz SENSOR, 2 samples per control period, 0.5 s of calibration, 100 ms watchdog, no hold timeout, 1 s session,
 * torque limit 0 (set it!), FELL beyond 1.2 rad for 20 samples (0.1 s); the actuator's limits (v_max,
 * max_acceleration, max_step_rate, microsteps_per_rev) 0: set those of your TWABR_ACTUATOR; INFO every 10 samples. */
void twabr_robot_default_config(twabr_robot_config_t *cfg);

/* Power-on: disarmed, zero torque, protocol version 1, robot seq 0 (also twabr_controller_init()). */
void twabr_robot_init(const twabr_robot_config_t *cfg);

/* A new host connection (USB-CDC DTR, a TCP accept): replay tracking and version start afresh. */
void twabr_robot_new_connection(void);

/* The main-loop poll: UART bytes in, watchdog, a sample when due, torque out. */
void twabr_robot_step(uint32_t now_us);

/* Host bytes (any split); each valid frame is acted on at now_us. */
void twabr_robot_receive(const uint8_t *data, size_t n, uint32_t now_us);

/* Watchdog, faults and the torque output at now_us (no frame sent). */
void twabr_robot_update(uint32_t now_us);

/* One sensor instant: read encoders and IMU, judge FELL, update, run the onboard controller when due
 * (then TELEMETRY), send SENSOR (SENSOR first). */
void twabr_robot_sample(uint32_t now_us);

/* Lockstep test mode only (docs/protocol.md): a SYNC frame with the robot's seq. A firmware never sends it. */
void twabr_robot_send_sync(uint32_t t_us);

/* Status. */
uint16_t twabr_robot_flags(void);          /* the flags the next SENSOR frame carries */
void twabr_robot_torque(float out[2]);     /* the command applied now, in the actuator's unit (N m, V, rad/s^2) */
void twabr_robot_step_rate(float out[2]);  /* TWABR_ACTUATOR_STEPPER: the step rate given to the HAL, microsteps/s */
uint8_t twabr_robot_actuator(void);        /* TWABR_ACTUATOR of this build */
float twabr_robot_command_limit(void);     /* the command's limit in its unit (INFO's) */
uint8_t twabr_robot_version(void);         /* protocol version spoken on this connection */
const twabr_link_stats_t *twabr_robot_link_stats(void);

/* Optional: called with every valid, new host frame the decoder passed, after the robot acted on it
 * (or ignored it, as a TORQUE while disarmed). NULL: none. */
typedef void (*twabr_frame_hook_t)(const twabr_frame_t *frame);
void twabr_robot_set_frame_hook(twabr_frame_hook_t hook);

#ifdef __cplusplus
}
#endif

#endif /* TWABR_ROBOT_H */
