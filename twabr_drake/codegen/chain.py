"""The generated robot-side chain: one SENSOR frame's raw values to two wheel torques.

:func:`emit` writes dependency-free C99 (``<stdint.h>`` and ``<math.h>`` only,
no heap, no recursion, every buffer static) implementing the C API of
``twabr_controller.h`` for the chain ``twabr run`` runs on the host
(``hardware/driver.py``, ``hardware/sensing.py``, the observer, the controller,
the reference shaper, the torque limit), with one frame per control period:

1. counts to x and alpha (``encoders_to_pose``), the complementary filter of
   the tilt with the calibrated gyro bias (``ComplementaryFilter``), the rates
   v and alpha_dot from the difference of two samples over the robot clock's
   t_us difference, theta_dot from the gyro less its bias (``HardwareDriver``);
2. the Luenberger prediction observer (``PredictionObserver``), for an
   observed loop: the step acts on xi(k) and then predicts
   xi(k+1) = A_d xi(k) + B_d u(k) + L (y(k) - C_d xi(k)), u(k) the limited torque;
3. the reference: the target of ``twabr_controller_set_reference``, as a step,
   or rate limited (``ReferenceShaper``: the step sees r(k), then r moves
   towards the target by at most rates Ts);
4. the controller's law (each controller kind's emitter, :mod:`.law`);
5. the command's limit (``Saturation``: each wheel clipped to +-the limit of the
   robot's actuator, in its unit: ``torque_limit`` N m, a DC motor's ``V_max`` V, a
   stepper's ``max_acceleration`` rad/s^2; a non-finite command gives zero and sets a
   status bit).

The chain ends in the actuator's command (the design model's input, ``options.actuator``):
a wheel torque (N m), a motor voltage (V) or a wheel acceleration relative to the body
(rad/s^2). What turns it into the motor's drive is the firmware's (``firmware/``): the PWM
duty V / V_max for a DC motor, the step rate a stepper's step generator integrates.

Calibration and arming follow ``HardwareDriver.calibrate`` and the C API of
the team's RULES: the gyro bias is the mean pitch-rate reading of the frames
given to ``twabr_controller_calibrate``, the tilt starts from the mean
accelerometer reading; ``twabr_controller_arm`` zeroes the integrators and the
rates, restarts the shaped reference at [0, 0] (as the host's shaper starts),
and starts the estimate from the sensors: [x, 0, alpha, 0, theta, 0] of the
last calibration frame and the calibrated tilt.
"""

from __future__ import annotations

import math

import numpy as np

from twabr_drake.codegen.cwriter import CWriter
from twabr_drake.errors import InputError
from twabr_drake.controllers.registry import get_controller
from twabr_drake.model.robot_file import fingerprint
from twabr_drake.model.settings import LinkSettings
from twabr_drake.hardware import protocol
from twabr_drake.model.actuators.config import COMMAND_UNITS, DC_MOTOR, STEPPER, TORQUE

# TWABR_CONTROLLER_ACTUATOR of the header: the firmware's TWABR_ACTUATOR codes (firmware/twabr_robot.h)
# and the protocol's (protocol.ACTUATOR_CODES)
ACTUATOR_CODES = protocol.ACTUATOR_CODES

HEADER = "twabr_controller.h"
SOURCE = "twabr_controller.c"

# Status bits of twabr_controller_status().
STATUS_NONFINITE = 1  # the law gave a non-finite torque: zero torque applied
STATUS_QP_LIMIT = 2  # MPC: the QP solver hit its iteration limit (the LQR input was applied)
STATUS_QP_FAILED = 4  # MPC: the QP was infeasible or singular (the LQR input was applied)


def law_emitter(controller: str):
    """The controller's C emitter ``emit_law(design, params, options, writer)``: its
    registry entry's ``emit_c`` field (``controllers/<name>/codegen.py``)."""
    emitter = get_controller(controller).emit_c
    if emitter is None:
        raise InputError(f"code generation for {controller} is not available yet (its registry entry has no "
                         "emit_c)")
    return emitter


def _fingerprint(params, actuator=None) -> str:
    return fingerprint(params, actuator)


class CommandSpec:
    """The chain's command: the actuator's type, unit and limit (per wheel, in that unit), and
    the constants the firmware turns it into a drive with.

    Parameters
    ----------
    params : RobotParams (``torque_limit``, N m).
    actuator : ActuatorConfig, or None for the ideal torque source.
    """

    def __init__(self, params, actuator=None):
        self.actuator = None if actuator is None or actuator.is_ideal_torque else actuator
        self.type = TORQUE if self.actuator is None else self.actuator.type
        self.code = ACTUATOR_CODES[self.type]
        self.unit = COMMAND_UNITS[self.type]
        self.limit = params.torque_limit if self.actuator is None else self.actuator.command_limit(params)

    @classmethod
    def of(cls, params, actuator=None):
        return cls(params, actuator)

    def defines(self) -> list[str]:
        """The header's ``#define`` lines of the command (after the torque limit's)."""
        a = self.actuator
        out = [f"#define TWABR_CONTROLLER_ACTUATOR {self.code}  /* 0 torque (N m), 1 dc_motor (V), 2 stepper "
               "(rad/s^2): the firmware's TWABR_ACTUATOR */",
               f'#define TWABR_COMMAND_UNIT "{self.unit}"',
               f"#define TWABR_COMMAND_LIMIT {self.limit!r}  /* {self.unit} per wheel: the chain's command is "
               "clipped to it */"]
        if self.type == DC_MOTOR:
            out.append(f"#define TWABR_V_MAX {a.V_max!r}  /* V, the battery: PWM duty = V / TWABR_V_MAX */")
        if self.type == STEPPER:
            out += [f"#define TWABR_MAX_ACCELERATION {a.max_acceleration!r}  /* rad/s^2 */",
                    f"#define TWABR_MAX_STEP_RATE {a.max_step_rate!r}  /* microsteps/s */",
                    f"#define TWABR_MICROSTEPS_PER_REV {a.steps_per_rev * a.microsteps}  /* steps_per_rev x "
                    "microsteps */"]
        return out


def emit(design, params, options, precision: str = "double", reference_rates=None, link=None,
         robot_name: str = "robot", observed: bool | None = None) -> dict:
    """The generated C of one closed loop, as {filename: text}.

    Parameters
    ----------
    design : Design (A_d, B_d, Ts and the controller's gains; L when observed).
    params : RobotParams of the robot (r, b, torque limit, sample time: its fingerprint
        goes in the header).
    options : LoopOptions (the controller, its MPC settings; ``observed``).
    precision : "double" or "single" (``twabr_real``).
    reference_rates : (2,) m/s and rad/s: rate-limit the reference as ``ReferenceShaper``
        (a ``ReferencePlan``'s rates); None: the target is used as a step.
    link : LinkSettings (the encoders' counts per revolution, the filter's time constant);
        default ``LinkSettings()``.
    robot_name : for the header.
    observed : act on the observer's estimate; default ``options.observed``.
    """
    w = CWriter(precision)
    link = link if link is not None else LinkSettings()
    observed = options.observed if observed is None else observed
    if observed and design.L is None:
        raise InputError("code generation: an observed loop needs the design's observer gain L")
    if abs(design.Ts - params.sample_time) > 1e-12 * params.sample_time:
        raise InputError(f"code generation: the design's Ts {design.Ts} s is not the robot's sample time "
                         f"{params.sample_time} s")
    law = law_emitter(options.controller)(design, params, options, w)
    shaped = reference_rates is not None and not all(math.isinf(r) for r in reference_rates)
    steps = None
    if shaped:
        rates = np.asarray(reference_rates, dtype=float).reshape(2)
        if not np.all(rates >= 0):
            raise InputError(f"reference rates must be >= 0 (m/s, rad/s), got {rates.tolist()}")
        steps = rates * design.Ts  # as ReferenceShaper: its _step
    actuator = getattr(options, "actuator", None)
    info = dict(controller=options.controller, robot=robot_name, fingerprint=_fingerprint(params, actuator),
                Ts=design.Ts, precision=precision, observed=observed, law=law.description,
                shaped=shaped, rates=None if not shaped else [float(r) for r in reference_rates])
    command = CommandSpec.of(params, actuator)
    files = {HEADER: _header(w, params, link, info, command),
             SOURCE: _source(w, design, params, link, law, observed, steps, command)}
    files.update(law.files)
    return files


def _header(w, params, link, info, command) -> str:
    rates = "a step (no shaping)" if not info["shaped"] else \
        f"rate limited to {info['rates'][0]:.6g} m/s and {info['rates'][1]:.6g} rad/s (ReferenceShaper)"
    return f"""/* {HEADER}: generated by `twabr codegen`; do not edit.
 *
 * Controller: {info['controller']} ({info['law']}), acting on the
 *   {'Luenberger observer estimate' if info['observed'] else 'sensed state (encoder differences, gyro)'}.
 * Robot: {info['robot']}, fingerprint {info['fingerprint']} (12 hex digits of the sha256 of its
 *   physical values, as a gains file's designed_for: the gains are valid for this robot only).
 * Designed sample time: TWABR_TS = {info['Ts']!r} s. Call twabr_controller_step exactly once
 *   per period with that period's newest sensor frame.
 * Precision: {info['precision']} (twabr_real). Reference: {rates}.
 *
 * Units. Sensor frame (docs/protocol.md SENSOR): t_us robot clock, microseconds (wraps
 * at 2^32); enc_r, enc_l wheel encoder counts ({link.counts_per_rev} per revolution, forward
 * positive); acc[3] accelerometer, {protocol.ACCEL_LSB_PER_MS2!r} LSB per m/s^2 (body x forward,
 * y left, z up); gyro[3] rate gyro, {protocol.GYRO_LSB_PER_RADS!r} LSB per rad/s (gyro[1]: pitch
 * rate); flags as in the protocol (unused here).
 * Reference: x_r m, alpha_r rad. Command ("torque" in the API): [u_r, u_l] per wheel in
 * TWABR_COMMAND_UNIT ({command.unit}: {command_what(command.type)}), within +-TWABR_COMMAND_LIMIT. Estimate: [x m, v m/s, alpha rad, alpha_dot rad/s, theta rad,
 * theta_dot rad/s], the state the controller acted on in the last step.
 *
 * Dependencies: <stdint.h>, <math.h>; no heap, no recursion, all state static.
 */
#ifndef TWABR_CONTROLLER_H
#define TWABR_CONTROLLER_H

#include <stdint.h>

typedef {w.real} twabr_real;

#define TWABR_TS {info['Ts']!r}                 /* s, designed sample time */
#define TWABR_SAMPLE_TIME_US {round(info['Ts'] * 1e6)}u  /* us */
#define TWABR_CONTROLLER "{info['controller']}"
#define TWABR_FINGERPRINT "{info['fingerprint']}"
#define TWABR_PRECISION_{info['precision'].upper()} 1
#define TWABR_TORQUE_LIMIT {params.torque_limit!r}     /* N m per wheel (the robot file's torque_limit) */
{chr(10).join(command.defines())}
#define TWABR_COUNTS_PER_REV {link.counts_per_rev}
#define TWABR_NUM_STATES 6

/* twabr_controller_status() bits */
#define TWABR_STATUS_NONFINITE {STATUS_NONFINITE}  /* the law gave a non-finite torque: zero applied */
#define TWABR_STATUS_QP_LIMIT {STATUS_QP_LIMIT}  /* MPC: iteration limit hit: the LQR input applied */
#define TWABR_STATUS_QP_FAILED {STATUS_QP_FAILED}  /* MPC: no QP solution: the LQR input applied */

typedef struct {{
    uint32_t t_us;
    int32_t enc_r, enc_l;
    int16_t acc[3];
    int16_t gyro[3];
    uint16_t flags;
}} twabr_sensor_t;

void twabr_controller_init(void);                          /* power-on: reset everything */
void twabr_controller_calibrate(const twabr_sensor_t *s);  /* before ARM, at rest: gyro bias + tilt */
void twabr_controller_arm(void);                           /* at ARM: zero integrators, estimate from sensors */
void twabr_controller_set_reference(twabr_real x_r, twabr_real alpha_r);  /* m, rad */
void twabr_controller_step(const twabr_sensor_t *s, twabr_real torque[2]); /* once per period; TWABR_COMMAND_UNIT */
const twabr_real *twabr_controller_estimate(void);        /* x_hat[6] */
/* Host mode on a robot that can take over: once per period, the estimate follows the robot under
 * the torque applied (the host's), so that a lost host hands over to twabr_controller_step at once. */
void twabr_controller_track(const twabr_sensor_t *s, const twabr_real applied[2]);
void twabr_controller_hold(void);  /* the reference (target and shaped) := the estimate's x, alpha: hold here */
uint32_t twabr_controller_status(void);                    /* TWABR_STATUS_* bits of the last step */

#endif /* TWABR_CONTROLLER_H */
"""


def _source(w, design, params, link, law, observed, steps, command) -> str:
    n = w.num
    lines = [f"/* {SOURCE}: generated by `twabr codegen`; do not edit. See {HEADER}. */",
             f'#include "{HEADER}"', "#include <math.h>", ""]
    lines += [
        "/* Sensing (hardware/sensing.py, hardware/driver.py). */",
        f"#define TWO_PI {n(2 * math.pi)}",
        f"#define COUNTS_PER_REV {n(link.counts_per_rev)}",
        f"#define WHEEL_RADIUS {n(params.r)}       /* m */",
        f"#define TWO_HALF_TRACK {n(2 * params.b)}    /* m, 2 b */",
        f"#define ACCEL_LSB {n(protocol.ACCEL_LSB_PER_MS2)}  /* LSB per m/s^2 */",
        f"#define GYRO_LSB {n(protocol.GYRO_LSB_PER_RADS)}   /* LSB per rad/s */",
        f"#define FILTER_TAU {n(link.filter_tau)}     /* s, complementary filter crossover */",
        f"#define US_TO_S {n(1e-6)}",
        f"#define TORQUE_LIMIT {n(command.limit)}  /* {command.unit}: the command's limit (TWABR_COMMAND_LIMIT) */",
        f"#define SHAPED {1 if steps is not None else 0}",
        f"#define OBSERVED {1 if observed else 0}",
        f"#define TWABR_ATAN2 {w.fn('atan2')}",
        "",
        "static uint32_t law_status;  /* a law may set TWABR_STATUS_* bits in its step */",
    ]
    if steps is not None:
        lines.append(w.const_vector("REF_STEP", steps, "reference steps per sample: rates * Ts, m and rad"))
    if observed:
        lines.append(w.const_matrix("OBS_A", design.A_d, "A_d: the sampled model"))
        lines.append(w.const_matrix("OBS_B", design.B_d, f"B_d, per {command.unit}"))
        lines.append(w.const_matrix("OBS_L", design.L, "L: observer gain on y - C_d xi, y = [x, alpha, theta]"))
    lines += ["", "/* ---------------------------------------------------------------- control law */",
              law.source.strip(), "", _CHAIN]
    return "\n".join(lines) + "\n"


def command_what(kind: str) -> str:
    return {TORQUE: "wheel torque", DC_MOTOR: "motor voltage; PWM duty = u / TWABR_V_MAX",
            STEPPER: "wheel acceleration relative to the body; the step generator integrates it"}[kind]


_CHAIN = r"""
/* ---------------------------------------------------------------- chain */
static struct {
    int64_t sum_ax, sum_az, sum_gy;   /* calibration sums, raw LSB */
    uint32_t n_cal;
    int32_t cal_enc_r, cal_enc_l;
    uint32_t stamp;                    /* t_us of the newest frame */
    int has_stamp;
    twabr_real gyro_bias;              /* rad/s */
    twabr_real theta;                  /* rad, complementary filter */
    int has_theta;
    twabr_real last_x, last_alpha;     /* pose of the previous sample */
    int has_last;
    twabr_real sensed[6];              /* x, v, alpha, alpha_dot, theta, theta_dot */
    twabr_real xhat[6];                /* observer: the estimate of this sample */
    twabr_real used[6];                /* the state the last step acted on */
    twabr_real target[2], ref[2];      /* m, rad */
    uint32_t status;
} g;

void twabr_controller_init(void)
{
    int i;
    g.sum_ax = g.sum_az = g.sum_gy = 0;
    g.n_cal = 0;
    g.cal_enc_r = g.cal_enc_l = 0;
    g.stamp = 0;
    g.has_stamp = 0;
    g.gyro_bias = 0;
    g.theta = 0;
    g.has_theta = 0;
    g.last_x = g.last_alpha = 0;
    g.has_last = 0;
    for (i = 0; i < 6; ++i) g.sensed[i] = g.xhat[i] = g.used[i] = 0;
    g.target[0] = g.target[1] = g.ref[0] = g.ref[1] = 0;
    g.status = 0;
    law_status = 0;
    law_reset();
}

static void pose(const twabr_sensor_t *s, twabr_real *x, twabr_real *alpha)
{
    /* encoders_to_pose: beta = 2 pi counts / counts_per_rev; odometry() */
    twabr_real beta_r = TWO_PI * (twabr_real)s->enc_r / COUNTS_PER_REV;
    twabr_real beta_l = TWO_PI * (twabr_real)s->enc_l / COUNTS_PER_REV;
    *x = WHEEL_RADIUS * (beta_r + beta_l) / 2;
    *alpha = WHEEL_RADIUS * (beta_r - beta_l) / TWO_HALF_TRACK;
}

void twabr_controller_calibrate(const twabr_sensor_t *s)
{
    g.sum_ax += s->acc[0];
    g.sum_az += s->acc[2];
    g.sum_gy += s->gyro[1];
    g.n_cal += 1;
    g.cal_enc_r = s->enc_r;
    g.cal_enc_l = s->enc_l;
    g.stamp = s->t_us;
    g.has_stamp = 1;
}

void twabr_controller_arm(void)
{
    int i;
    twabr_real x0 = 0, alpha0 = 0;
    if (g.n_cal > 0) {
        twabr_real count = (twabr_real)g.n_cal;
        twabr_real mean_ax = (twabr_real)g.sum_ax / count;
        twabr_real mean_az = (twabr_real)g.sum_az / count;
        twabr_real mean_gy = (twabr_real)g.sum_gy / count;
        twabr_sensor_t last;
        g.gyro_bias = mean_gy / GYRO_LSB;
        g.theta = TWABR_ATAN2(-mean_ax, mean_az);
        g.has_theta = 1;
        last.enc_r = g.cal_enc_r;
        last.enc_l = g.cal_enc_l;
        pose(&last, &x0, &alpha0);
    }
    g.sum_ax = g.sum_az = g.sum_gy = 0;
    g.n_cal = 0;
    g.has_last = 0;
    for (i = 0; i < 6; ++i) g.sensed[i] = 0;
    g.xhat[0] = x0; g.xhat[1] = 0; g.xhat[2] = alpha0; g.xhat[3] = 0; g.xhat[4] = g.theta; g.xhat[5] = 0;
    for (i = 0; i < 6; ++i) g.used[i] = g.xhat[i];
    g.ref[0] = g.ref[1] = 0;
    g.status = 0;
    law_reset();
}

void twabr_controller_set_reference(twabr_real x_r, twabr_real alpha_r)
{
    g.target[0] = x_r;
    g.target[1] = alpha_r;
}

static void sense(const twabr_sensor_t *s)
{
    twabr_real dt = 0, omega, a_x, a_z, measured, x, alpha;
    if (g.has_stamp) dt = (twabr_real)(uint32_t)(s->t_us - g.stamp) * US_TO_S;
    g.stamp = s->t_us;
    g.has_stamp = 1;
    omega = (twabr_real)s->gyro[1] / GYRO_LSB - g.gyro_bias;
    a_x = (twabr_real)s->acc[0] / ACCEL_LSB;
    a_z = (twabr_real)s->acc[2] / ACCEL_LSB;
    measured = TWABR_ATAN2(-a_x, a_z);
    if (!g.has_theta || !isfinite(g.theta)) {
        g.theta = measured;
        g.has_theta = 1;
    } else {
        twabr_real k = FILTER_TAU / (FILTER_TAU + (dt > 0 ? dt : 0));
        g.theta = k * (g.theta + omega * dt) + (1 - k) * measured;
    }
    pose(s, &x, &alpha);
    if (g.has_last && dt > 0) {
        g.sensed[1] = (x - g.last_x) / dt;
        g.sensed[3] = (alpha - g.last_alpha) / dt;
    }
    g.last_x = x;
    g.last_alpha = alpha;
    g.has_last = 1;
    g.sensed[0] = x;
    g.sensed[2] = alpha;
    g.sensed[4] = g.theta;
    g.sensed[5] = omega;
}

/* The prediction observer's update with the torque u applied this period (nothing without one). */
static void observe(const twabr_real u[2])
{
#if OBSERVED
    int i, j;
    twabr_real e[3], next[6];
    e[0] = g.sensed[0] - g.xhat[0];
    e[1] = g.sensed[2] - g.xhat[2];
    e[2] = g.sensed[4] - g.xhat[4];
    for (i = 0; i < 6; ++i) {
        twabr_real a = 0, b = 0, c = 0;
        for (j = 0; j < 6; ++j) a += OBS_A[i][j] * g.xhat[j];
        for (j = 0; j < 2; ++j) b += OBS_B[i][j] * u[j];
        for (j = 0; j < 3; ++j) c += OBS_L[i][j] * e[j];
        next[i] = a + b + c;
    }
    for (i = 0; i < 6; ++i) g.xhat[i] = next[i];
#else
    (void)u;
#endif
}

void twabr_controller_step(const twabr_sensor_t *s, twabr_real torque[2])
{
    int i;
    twabr_real r[2], u[2];
    sense(s);
#if SHAPED
    r[0] = g.ref[0];
    r[1] = g.ref[1];
    for (i = 0; i < 2; ++i) {
        twabr_real d = g.target[i] - g.ref[i];
        g.ref[i] += d < -REF_STEP[i] ? -REF_STEP[i] : (d > REF_STEP[i] ? REF_STEP[i] : d);
    }
#else
    r[0] = g.target[0];
    r[1] = g.target[1];
#endif
    for (i = 0; i < 6; ++i) g.used[i] = OBSERVED ? g.xhat[i] : g.sensed[i];
    law_status = 0;
    law_step(g.used, r, u);
    g.status = law_status;
    for (i = 0; i < 2; ++i) {
        if (!isfinite(u[i])) {
            u[0] = u[1] = 0;
            g.status |= TWABR_STATUS_NONFINITE;
            break;
        }
    }
    for (i = 0; i < 2; ++i) {
        /* Saturation: min(max(u, -limit), limit) */
        twabr_real v = u[i] < -TORQUE_LIMIT ? -TORQUE_LIMIT : u[i];
        u[i] = v > TORQUE_LIMIT ? TORQUE_LIMIT : v;
    }
    observe(u);
    torque[0] = u[0];
    torque[1] = u[1];
}

void twabr_controller_track(const twabr_sensor_t *s, const twabr_real applied[2])
{
    int i;
    sense(s);
    for (i = 0; i < 6; ++i) g.used[i] = OBSERVED ? g.xhat[i] : g.sensed[i];
    observe(applied);
}

void twabr_controller_hold(void)
{
    g.target[0] = g.ref[0] = g.used[0];
    g.target[1] = g.ref[1] = g.used[2];
}

const twabr_real *twabr_controller_estimate(void) { return g.used; }

uint32_t twabr_controller_status(void) { return g.status; }
"""
