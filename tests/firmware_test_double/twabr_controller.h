/* TEST DOUBLE of the generated controller API (RULES.md / firmware/README.md).
 *
 * NOT a controller: it balances nothing. It exists only so the firmware core's onboard mode and
 * the Cortex-M4 runner can be tested before and apart from `twabr codegen`. Every output is a
 * simple closed form of its inputs that the tests recompute independently:
 *   calibrate: accumulates the count and the sum of gyro[1] (pitch rate)
 *   arm:       bias = mean gyro[1] of the calibration samples (0 if none); resets the step count
 *   step:      torque[0] = GAIN * (gyro[1] - bias) + REF_GAIN * x_r,
 *              torque[1] = GAIN * (gyro[1] - bias) - REF_GAIN * alpha_r
 *   estimate:  {steps since arm, calibration samples, bias, x_r, alpha_r, t_us of the last step}
 */
#ifndef TWABR_CONTROLLER_H
#define TWABR_CONTROLLER_H

#include <stdint.h>

#ifndef TWABR_TEST_DOUBLE_REAL
#define TWABR_TEST_DOUBLE_REAL float
#endif
typedef TWABR_TEST_DOUBLE_REAL twabr_real;

#define TWABR_TS 0.01
#define TWABR_TEST_DOUBLE_GAIN 0.001
#define TWABR_TEST_DOUBLE_REF_GAIN 0.5

typedef struct {
    uint32_t t_us;
    int32_t enc_r, enc_l;
    int16_t acc[3];
    int16_t gyro[3];
    uint16_t flags;
} twabr_sensor_t;

void twabr_controller_init(void);
void twabr_controller_calibrate(const twabr_sensor_t *s);
void twabr_controller_arm(void);
void twabr_controller_set_reference(twabr_real x_r, twabr_real alpha_r);
void twabr_controller_step(const twabr_sensor_t *s, twabr_real torque[2]);
void twabr_controller_track(const twabr_sensor_t *s, const twabr_real applied[2]);
void twabr_controller_hold(void);
const twabr_real *twabr_controller_estimate(void);

#endif
