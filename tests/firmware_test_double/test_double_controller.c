/* TEST DOUBLE of the generated controller (see twabr_controller.h here): not a controller. */
#include "twabr_controller.h"

static struct {
    uint32_t calib_n;
    double calib_sum;
    twabr_real bias, x_r, alpha_r;
    uint32_t steps;
    twabr_real est[6];
} C;

void twabr_controller_init(void)
{
    C.calib_n = 0;
    C.calib_sum = 0.0;
    C.bias = C.x_r = C.alpha_r = 0;
    C.steps = 0;
    for (int i = 0; i < 6; i++) {
        C.est[i] = 0;
    }
}

void twabr_controller_calibrate(const twabr_sensor_t *s)
{
    C.calib_n++;
    C.calib_sum += s->gyro[1];
}

void twabr_controller_arm(void)
{
    C.bias = C.calib_n ? (twabr_real)(C.calib_sum / C.calib_n) : 0;
    C.est[1] = (twabr_real)C.calib_n;
    C.calib_n = 0;
    C.calib_sum = 0.0;
    C.steps = 0;
}

void twabr_controller_set_reference(twabr_real x_r, twabr_real alpha_r)
{
    C.x_r = x_r;
    C.alpha_r = alpha_r;
}

void twabr_controller_step(const twabr_sensor_t *s, twabr_real torque[2])
{
    twabr_real rate = (twabr_real)s->gyro[1] - C.bias;
    torque[0] = (twabr_real)TWABR_TEST_DOUBLE_GAIN * rate + (twabr_real)TWABR_TEST_DOUBLE_REF_GAIN * C.x_r;
    torque[1] = (twabr_real)TWABR_TEST_DOUBLE_GAIN * rate - (twabr_real)TWABR_TEST_DOUBLE_REF_GAIN * C.alpha_r;
    C.steps++;
    C.est[0] = (twabr_real)C.steps;
    C.est[2] = C.bias;
    C.est[3] = C.x_r;
    C.est[4] = C.alpha_r;
    C.est[5] = (twabr_real)s->t_us;
}

/* Host mode: counts the periods it was handed the applied torque (est[1] after the first). */
void twabr_controller_track(const twabr_sensor_t *s, const twabr_real applied[2])
{
    (void)s;
    C.steps++;
    C.est[1] = applied[0];
}

/* HOLD: the double's reference goes to 0 (its torque then shows the rate term only). */
void twabr_controller_hold(void)
{
    C.x_r = C.alpha_r = 0;
}

const twabr_real *twabr_controller_estimate(void)
{
    return C.est;
}
