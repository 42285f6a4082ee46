/* twabr_robot.c - the robot side of the TWABR link: sessions, arming, the watchdog, FELL,
 * host mode and onboard mode, and HOLD (docs/protocol.md, versions 1 and 2). Static state, no heap.
 *
 * A lost host (no accepted frame for watchdog_us while armed): a robot built with a controller
 * holds (its controller runs on, the reference frozen where the robot is, HOLD set), in onboard
 * mode and in host mode alike (host mode keeps the controller's estimate tracking the robot,
 * so the handover is immediate); without one it zeroes the torque and disarms (WATCHDOG).
 *
 * The command is the actuator's (TWABR_ACTUATOR): a torque (N m), a voltage (V: the HAL gets the
 * PWM duty V / v_max) or a wheel acceleration (rad/s^2: integrated here into the step rate the HAL
 * gets, microsteps/s), each clipped to its own limit. In protocol v2 the robot announces its
 * actuator (INFO) when the host first speaks v2 and, while disarmed, every info_every samples. */
#include "twabr_robot.h"

#include <math.h>

#include "twabr_hal.h"

#if TWABR_WITH_CONTROLLER
#include "twabr_controller.h"
#ifndef TWABR_CONTROLLER_ACTUATOR
#define TWABR_CONTROLLER_ACTUATOR TWABR_ACTUATOR_TORQUE /* generated before the actuators: N m */
#endif
#if TWABR_CONTROLLER_ACTUATOR != TWABR_ACTUATOR
#error "twabr_controller.h was generated for another actuator: build with -DTWABR_ACTUATOR=<its TWABR_CONTROLLER_ACTUATOR>"
#endif
#endif

#define TWO_PI_F 6.28318530717958647692f

#define RX_CHUNK 64u

typedef struct {
    uint32_t t_us;
    int32_t enc_r, enc_l;
    int16_t acc[3];
    int16_t gyro[3];
    uint16_t flags;
} sample_t;

static struct {
    twabr_robot_config_t cfg;
    twabr_decoder_t decoder;
    twabr_frame_hook_t hook;
    uint8_t version;          /* spoken on this connection: 1 until a valid v2 host frame */
    uint8_t armed;
    uint8_t onboard;          /* armed in onboard mode */
    uint8_t fell;             /* latched until an ARM finds the robot upright */
    uint8_t watchdog;         /* tripped; cleared by ARM, DISARM or a new session */
    uint8_t hold;             /* the host was lost: the controller holds the robot where it was */
    uint8_t tracking;         /* host mode with a controller: its estimate follows the robot */
    uint32_t hold_since_us;
    uint8_t ack_valid;
    uint16_t ack_seq;
    uint16_t seq;             /* robot -> host, one counter for every frame type */
    uint8_t have_rx;
    uint32_t last_rx_us;      /* newest valid host frame */
    uint32_t last_cmd_us;     /* newest frame that feeds the watchdog */
    float command[2];         /* host mode: the last TORQUE received while armed, clipped */
    float onboard_torque[2];  /* onboard mode: the controller's last torque, clipped */
    float applied[2];         /* the command applied, in the actuator's unit */
    float rate[2];            /* stepper: the step rate given to the HAL, microsteps/s */
    uint32_t rate_us;         /* stepper: the time the rate was last advanced to */
    uint8_t rate_started;
    uint8_t driving;          /* stepper: applied[] was an armed command since rate_us (else: ramp down) */
    uint16_t info_count;      /* v2, disarmed: SENSOR frames since the last INFO */
    uint8_t info_sent;        /* an INFO went out since the last SENSOR frame (it stands before this one) */
    float reference[2];       /* x_r (m), alpha_r (rad) */
    uint8_t started;
    uint32_t next_sample_us;
    uint16_t tilted;          /* samples in a row beyond fell_angle */
    uint32_t samples_since_arm;
    sample_t last;
#if TWABR_WITH_CONTROLLER
    twabr_sensor_t calib[TWABR_CALIB_MAX];
    uint16_t calib_next, calib_count;
#endif
} R;

void twabr_robot_default_config(twabr_robot_config_t *cfg)
{
    cfg->sensor_period_us = 5000u;
    cfg->samples_per_control = 2u;
    cfg->calib_samples = 100u;
    cfg->watchdog_us = 100000u;
    cfg->hold_timeout_us = 0u;
    cfg->session_us = 1000000u;
    cfg->torque_limit = 0.0f;
    cfg->fell_angle = 1.2f;
    cfg->fell_samples = 20u;
    cfg->v_max = 0.0f;
    cfg->max_acceleration = 0.0f;
    cfg->max_step_rate = 0.0f;
    cfg->microsteps_per_rev = 0u;
    cfg->info_every = 10u;
}

static void new_session(void)
{
    twabr_decoder_new_session(&R.decoder);
    R.version = TWABR_V1;
    R.ack_valid = 0;
    R.ack_seq = 0;
    R.watchdog = 0;
    R.have_rx = 0;
    R.reference[0] = R.reference[1] = 0.0f;
    R.info_count = 0;
}

static void send(uint8_t type, const uint8_t *payload, size_t n);
static void drive(void);

/* The limit of the command, in its unit. */
float twabr_robot_command_limit(void)
{
#if TWABR_ACTUATOR == TWABR_ACTUATOR_DC_MOTOR
    return R.cfg.v_max;
#elif TWABR_ACTUATOR == TWABR_ACTUATOR_STEPPER
    return R.cfg.max_acceleration;
#else
    return R.cfg.torque_limit;
#endif
}

uint8_t twabr_robot_actuator(void)
{
    return (uint8_t)TWABR_ACTUATOR;
}

/* v2: the robot's actuator, its command's unit and limit. */
static void send_info(void)
{
    uint8_t p[TWABR_INFO_SIZE];
    p[0] = (uint8_t)TWABR_ACTUATOR;
#if TWABR_ACTUATOR == TWABR_ACTUATOR_DC_MOTOR
    p[1] = (uint8_t)TWABR_UNIT_VOLT;
#elif TWABR_ACTUATOR == TWABR_ACTUATOR_STEPPER
    p[1] = (uint8_t)TWABR_UNIT_RAD_S2;
#else
    p[1] = (uint8_t)TWABR_UNIT_NM;
#endif
    twabr_put_u16(p + 2, 0u);
    twabr_put_f32(p + 4, twabr_robot_command_limit());
    send(TWABR_INFO, p, sizeof p);
    R.info_count = 0;
    R.info_sent = 1;
}

void twabr_robot_init(const twabr_robot_config_t *cfg)
{
    memset(&R, 0, sizeof R);
    R.cfg = *cfg;
    if (R.cfg.samples_per_control == 0u) {
        R.cfg.samples_per_control = 1u;
    }
#if TWABR_WITH_CONTROLLER
    if (R.cfg.calib_samples > TWABR_CALIB_MAX) {
        R.cfg.calib_samples = TWABR_CALIB_MAX;
    }
    twabr_controller_init();
#endif
    twabr_decoder_init(&R.decoder, TWABR_ACCEPT_HOST_FRAMES, (1u << (TWABR_V1 - 1)) | (1u << (TWABR_V2 - 1)));
    new_session();
    drive();                                      /* zero: no torque, duty or step rate */
}

void twabr_robot_new_connection(void)
{
    new_session();
}

void twabr_robot_set_frame_hook(twabr_frame_hook_t hook)
{
    R.hook = hook;
}

/* |v| <= the command's limit; NaN or infinity as zero. */
static float safe_torque(float v)
{
    float limit = twabr_robot_command_limit();
    if (!isfinite(v)) {
        return 0.0f;
    }
    if (v > limit) {
        return limit;
    }
    if (v < -limit) {
        return -limit;
    }
    return v;
}

static int32_t elapsed(uint32_t now, uint32_t then)
{
    return (int32_t)(now - then); /* wrap-safe; negative when now is before then */
}

static void disarm(void)
{
    R.armed = 0;
    R.onboard = 0;
    R.hold = 0;
    R.tracking = 0;
    R.command[0] = R.command[1] = 0.0f;
    R.onboard_torque[0] = R.onboard_torque[1] = 0.0f;
}

static void ack(uint16_t seq)
{
    R.ack_seq = seq;
    R.ack_valid = 1;
}

static int upright_now(void)
{
    float tilt = atan2f(-(float)R.last.acc[0], (float)R.last.acc[2]);
    return R.cfg.fell_samples == 0u || fabsf(tilt) <= R.cfg.fell_angle;
}

#if TWABR_WITH_CONTROLLER
/* The controller from the rest samples kept before ARM (gyro bias, tilt, encoder origin). */
static void controller_start(void)
{
    uint16_t n = R.calib_count, i;
    uint16_t first = (uint16_t)((R.calib_next + TWABR_CALIB_MAX - n) % TWABR_CALIB_MAX);
    for (i = 0; i < n; i++) {
        twabr_controller_calibrate(&R.calib[(first + i) % TWABR_CALIB_MAX]);
    }
    twabr_controller_arm();
    twabr_controller_set_reference((twabr_real)R.reference[0], (twabr_real)R.reference[1]);
    R.samples_since_arm = 0;
}
#endif

static void arm(const twabr_frame_t *f, uint32_t now_us)
{
    uint8_t mode = f->version == TWABR_V2 ? f->payload[0] : TWABR_MODE_HOST;
    if (mode != TWABR_MODE_HOST && mode != TWABR_MODE_ONBOARD) {
        return;                                   /* unknown mode: ignored, not acknowledged */
    }
#if !TWABR_WITH_CONTROLLER
    if (mode == TWABR_MODE_ONBOARD) {
        return;                                   /* no controller built in */
    }
#endif
    if (R.armed && !R.hold && R.onboard != (mode == TWABR_MODE_ONBOARD)) {
        return;                                   /* a mode change needs a DISARM first (or a HOLD) */
    }
    if ((twabr_hal_faults() & TWABR_FLAG_FELL) || !upright_now()) {
        return;                                   /* lying on the floor: stays disarmed */
    }
    R.last_cmd_us = now_us;
    R.watchdog = 0;
    R.fell = 0;
    R.tilted = 0;
    ack(f->seq);
    if (mode == TWABR_MODE_HOST) {
#if TWABR_WITH_CONTROLLER
        if (!R.armed) {
            controller_start();                   /* tracking: ready to take over a lost host */
        }
        R.tracking = 1;
#endif
        R.armed = 1;
        R.onboard = 0;
        R.hold = 0;                               /* a HOLD ends: the host drives again */
        R.command[0] = R.command[1] = 0.0f;       /* only a TORQUE received from now on moves the wheels */
        return;
    }
#if TWABR_WITH_CONTROLLER
    if (R.armed) {
        R.onboard = 1;                            /* already armed onboard (a keep-alive), or holding */
        R.hold = 0;
        R.tracking = 0;
        return;
    }
    controller_start();
    R.armed = 1;
    R.onboard = 1;
    R.onboard_torque[0] = R.onboard_torque[1] = 0.0f;
#endif
}

/* Stepper: the step rate advanced to now_us with the acceleration applied since the last advance
 * (an armed command), or ramped towards 0 at max_acceleration (disarmed), within +-max_step_rate. */
static void advance_rate(uint32_t now_us)
{
#if TWABR_ACTUATOR == TWABR_ACTUATOR_STEPPER
    float per_rad = (float)R.cfg.microsteps_per_rev / TWO_PI_F; /* microsteps per rad */
    float dt, limit = R.cfg.max_step_rate;
    int i;
    if (!R.rate_started) {
        R.rate_started = 1;
        R.rate_us = now_us;
        return;
    }
    dt = (float)elapsed(now_us, R.rate_us) * 1e-6f;
    if (dt <= 0.0f) {
        return;                                   /* not later than the last advance (or before it) */
    }
    R.rate_us = now_us;
    for (i = 0; i < 2; i++) {
        float r = R.rate[i];
        if (R.driving) {
            r += R.applied[i] * per_rad * dt;
        } else {
            float slow = R.cfg.max_acceleration * per_rad * dt;
            r = r > slow ? r - slow : (r < -slow ? r + slow : 0.0f);
        }
        R.rate[i] = r > limit ? limit : (r < -limit ? -limit : r);
    }
#else
    (void)now_us;
#endif
}

/* The command to the motors through the HAL's output of this actuator. */
static void drive(void)
{
#if TWABR_ACTUATOR == TWABR_ACTUATOR_DC_MOTOR
    float v_max = R.cfg.v_max;
    twabr_hal_set_pwm(v_max > 0.0f ? R.applied[0] / v_max : 0.0f, v_max > 0.0f ? R.applied[1] / v_max : 0.0f);
#elif TWABR_ACTUATOR == TWABR_ACTUATOR_STEPPER
    R.driving = R.armed;
    twabr_hal_set_step_rate(R.rate[0], R.rate[1]);
#else
    twabr_hal_set_torque(R.applied[0], R.applied[1]);
#endif
}

/* The command of the current state to the motors at now_us: the host's or the controller's while armed, else 0. */
static void output(uint32_t now_us)
{
    advance_rate(now_us);
    if (R.armed) {
        const float *u = R.onboard ? R.onboard_torque : R.command;
        R.applied[0] = u[0];
        R.applied[1] = u[1];
    } else {
        R.applied[0] = R.applied[1] = 0.0f;
    }
    drive();
}

static void handle(const twabr_frame_t *f, uint32_t now_us)
{
    if (f->version == TWABR_V2 && R.version != TWABR_V2) {
        R.version = TWABR_V2;                     /* speak v2 for the rest of this connection */
        if (R.cfg.info_every > 0u) {
            send_info();                          /* and say what the wheels take */
        }
    }
    R.have_rx = 1;
    R.last_rx_us = now_us;
    switch (f->type) {
    case TWABR_TORQUE:
        R.last_cmd_us = now_us;
        if (R.armed && !R.onboard) {              /* while disarmed: never stored, never applied later */
            R.command[0] = safe_torque(twabr_get_f32(f->payload));
            R.command[1] = safe_torque(twabr_get_f32(f->payload + 4));
            ack(f->seq);
        }
        break;
    case TWABR_ARM:
        arm(f, now_us);
        break;
    case TWABR_DISARM:
        disarm();
        R.watchdog = 0;
        ack(f->seq);
        break;
    case TWABR_HEARTBEAT:
        R.last_cmd_us = now_us;
        ack(f->seq);
        break;
    case TWABR_REFERENCE: {
        float x_r = twabr_get_f32(f->payload), alpha_r = twabr_get_f32(f->payload + 4);
        R.last_cmd_us = now_us;
        if (isfinite(x_r) && isfinite(alpha_r)) {
            R.reference[0] = x_r;
            R.reference[1] = alpha_r;
#if TWABR_WITH_CONTROLLER
            if (R.onboard) {
                twabr_controller_set_reference((twabr_real)x_r, (twabr_real)alpha_r);
                R.hold = 0;                       /* the host is back: its reference again */
            }
#endif
            ack(f->seq);
        }
        break;
    }
    default:
        break;
    }
    output(now_us);                               /* a TORQUE moves, a DISARM stops the motors at once */
    if (R.hook) {
        R.hook(f);
    }
}

void twabr_robot_receive(const uint8_t *data, size_t n, uint32_t now_us)
{
    twabr_frame_t frame;
    size_t i;
    for (i = 0; i < n; i++) {
        if (twabr_decoder_push(&R.decoder, data[i], &frame)) {
            handle(&frame, now_us);
        }
    }
}

void twabr_robot_update(uint32_t now_us)
{
    uint16_t hw = twabr_hal_faults();
    if (hw & TWABR_FLAG_FELL) {
        R.fell = 1;
    }
    if (R.armed && !R.fell && !(hw & TWABR_FLAG_WATCHDOG) && !R.hold &&
        elapsed(now_us, R.last_cmd_us) > (int32_t)R.cfg.watchdog_us && (R.onboard || R.tracking)) {
#if TWABR_WITH_CONTROLLER
        R.hold = 1;                               /* the host is lost: hold where the robot is */
        R.hold_since_us = now_us;
        R.onboard = 1;
        R.tracking = 0;
        twabr_controller_hold();
#endif
    }
    if (R.armed && (R.fell || (hw & TWABR_FLAG_WATCHDOG) ||
                    (!R.hold && elapsed(now_us, R.last_cmd_us) > (int32_t)R.cfg.watchdog_us) ||
                    (R.hold && R.cfg.hold_timeout_us > 0u &&
                     elapsed(now_us, R.hold_since_us) > (int32_t)R.cfg.hold_timeout_us))) {
        if (!R.fell) {
            R.watchdog = 1;
        }
        disarm();
    }
    if (!R.armed && R.have_rx && R.cfg.session_us > 0u && elapsed(now_us, R.last_rx_us) > (int32_t)R.cfg.session_us) {
        new_session();                            /* a silent link: the next host starts afresh */
    }
    output(now_us);
}

uint16_t twabr_robot_flags(void)
{
    uint16_t hw = twabr_hal_faults();
    uint16_t flags = 0;
    if (R.armed) {
        flags |= TWABR_FLAG_ARMED;
    }
    if (R.fell || (hw & TWABR_FLAG_FELL)) {
        flags |= TWABR_FLAG_FELL;
    }
    if (R.watchdog || (hw & TWABR_FLAG_WATCHDOG)) {
        flags |= TWABR_FLAG_WATCHDOG;
    }
    if (R.version == TWABR_V2 && R.ack_valid) {
        flags |= TWABR_FLAG_ACK_VALID;
    }
    if (R.armed && R.onboard) {
        flags |= TWABR_FLAG_ONBOARD;
    }
    if (hw & TWABR_FLAG_STEPS_LOST) {
        flags |= TWABR_FLAG_STEPS_LOST;
    }
    if (R.armed && R.hold) {
        flags |= TWABR_FLAG_HOLD;
    }
#if TWABR_WITH_CONTROLLER
    flags |= TWABR_FLAG_CAN_HOLD;
#endif
    return flags;
}

static void send(uint8_t type, const uint8_t *payload, size_t n)
{
    uint8_t wire[TWABR_MAX_WIRE];
    size_t len = twabr_frame_encode(R.version, type, R.seq, payload, n, wire);
    R.seq = (uint16_t)(R.seq + 1u);
    if (len) {
        twabr_hal_uart_write(wire, len);
    }
}

static void send_sensor(const sample_t *s)
{
    uint8_t p[TWABR_SENSOR_V2_SIZE];
    int i;
    twabr_put_u32(p, s->t_us);
    twabr_put_u32(p + 4, (uint32_t)s->enc_r);
    twabr_put_u32(p + 8, (uint32_t)s->enc_l);
    for (i = 0; i < 3; i++) {
        twabr_put_u16(p + 12 + 2 * i, (uint16_t)s->acc[i]);
        twabr_put_u16(p + 18 + 2 * i, (uint16_t)s->gyro[i]);
    }
    twabr_put_u16(p + 24, s->flags);
    twabr_put_u16(p + 26, R.ack_valid ? R.ack_seq : 0u);
    send(TWABR_SENSOR, p, R.version == TWABR_V2 ? TWABR_SENSOR_V2_SIZE : TWABR_SENSOR_V1_SIZE);
}

#if TWABR_WITH_CONTROLLER
static void to_sensor(const sample_t *s, twabr_sensor_t *out)
{
    int i;
    out->t_us = s->t_us;
    out->enc_r = s->enc_r;
    out->enc_l = s->enc_l;
    for (i = 0; i < 3; i++) {
        out->acc[i] = s->acc[i];
        out->gyro[i] = s->gyro[i];
    }
    out->flags = s->flags;
}

/* One control period in onboard mode: the generated controller, then TELEMETRY. */
static void control(const sample_t *s)
{
    twabr_sensor_t in;
    twabr_real torque[2] = {0, 0};
    const twabr_real *x_hat;
    uint8_t p[TWABR_TELEMETRY_SIZE];
    uint32_t c0, cycles;
    int i;
    to_sensor(s, &in);
    c0 = twabr_hal_cycles();
    twabr_controller_step(&in, torque);
    cycles = twabr_hal_cycles() - c0;
    R.onboard_torque[0] = safe_torque((float)torque[0]);
    R.onboard_torque[1] = safe_torque((float)torque[1]);
    advance_rate(s->t_us);                        /* the old command up to now, the new one from now on */
    R.applied[0] = R.onboard_torque[0];
    R.applied[1] = R.onboard_torque[1];
    drive();
    x_hat = twabr_controller_estimate();
    twabr_put_u32(p, s->t_us);
    for (i = 0; i < 6; i++) {
        twabr_put_f32(p + 4 + 4 * i, (float)x_hat[i]);
    }
    twabr_put_f32(p + 28, R.applied[0]);
    twabr_put_f32(p + 32, R.applied[1]);
    twabr_put_f32(p + 36, R.reference[0]);
    twabr_put_f32(p + 40, R.reference[1]);
    twabr_put_u32(p + 44, cycles);
    twabr_put_u16(p + 48, twabr_robot_flags());
    twabr_put_u16(p + 50, R.ack_valid ? R.ack_seq : 0u);
    send(TWABR_TELEMETRY, p, TWABR_TELEMETRY_SIZE);
}
#endif

void twabr_robot_sample(uint32_t now_us)
{
    sample_t s;
    int run_control = 0;
    s.t_us = now_us;
    twabr_hal_read_encoders(&s.enc_r, &s.enc_l);
    twabr_hal_read_imu(s.acc, s.gyro);
    R.last = s;
    if (R.cfg.fell_samples > 0u) {
        if (!upright_now()) {
            if (R.tilted < R.cfg.fell_samples) {
                R.tilted++;
            }
            if (R.tilted >= R.cfg.fell_samples) {
                R.fell = 1;
            }
        } else {
            R.tilted = 0;
        }
    }
    twabr_robot_update(now_us);
    if (R.armed && (R.onboard || R.tracking)) {
        run_control = R.samples_since_arm % R.cfg.samples_per_control == 0u;
        R.samples_since_arm++;
    }
    s.flags = twabr_robot_flags();
#if TWABR_WITH_CONTROLLER
    if (!R.armed && R.cfg.calib_samples > 0u) {   /* at rest before ARM: kept for calibration */
        to_sensor(&s, &R.calib[R.calib_next]);
        R.calib_next = (uint16_t)((R.calib_next + 1u) % TWABR_CALIB_MAX);
        if (R.calib_count < R.cfg.calib_samples) {
            R.calib_count++;
        }
    }
#endif
    if (R.version == TWABR_V2 && !R.armed && R.cfg.info_every > 0u) { /* disarmed: announced again now and then */
        if (!R.info_sent) {
            if (R.info_count >= R.cfg.info_every - 1u) {
                send_info();
            } else {
                R.info_count++;
            }
        }
    }
    R.info_sent = 0;
    send_sensor(&s);
#if TWABR_WITH_CONTROLLER
    if (run_control && R.onboard) {
        control(&s);
    } else if (run_control) {                     /* host mode: the estimate follows the host's torque */
        twabr_sensor_t in;
        twabr_real applied[2];
        to_sensor(&s, &in);
        applied[0] = (twabr_real)R.applied[0];
        applied[1] = (twabr_real)R.applied[1];
        twabr_controller_track(&in, applied);
    }
#else
    (void)run_control;
#endif
}

void twabr_robot_step(uint32_t now_us)
{
    uint8_t buf[RX_CHUNK];
    size_t n;
    while ((n = twabr_hal_uart_read(buf, sizeof buf)) > 0u) {
        twabr_robot_receive(buf, n, now_us);
    }
    twabr_robot_update(now_us);
    if (R.cfg.sensor_period_us == 0u) {
        return;
    }
    if (!R.started) {
        R.started = 1;
        R.next_sample_us = now_us + R.cfg.sensor_period_us;
        return;
    }
    if (elapsed(now_us, R.next_sample_us) >= 0) {
        twabr_robot_sample(now_us);
        R.next_sample_us += R.cfg.sensor_period_us;
        if (elapsed(now_us, R.next_sample_us) >= 0) {
            R.next_sample_us = now_us + R.cfg.sensor_period_us; /* fell behind: do not try to catch up */
        }
    }
}

void twabr_robot_send_sync(uint32_t t_us)
{
    uint8_t p[4];
    twabr_put_u32(p, t_us);
    send(TWABR_SYNC, p, sizeof p);
}

void twabr_robot_torque(float out[2])
{
    out[0] = R.applied[0];
    out[1] = R.applied[1];
}

void twabr_robot_step_rate(float out[2])
{
    out[0] = R.rate[0];
    out[1] = R.rate[1];
}

uint8_t twabr_robot_version(void)
{
    return R.version;
}

const twabr_link_stats_t *twabr_robot_link_stats(void)
{
    return &R.decoder.stats;
}
