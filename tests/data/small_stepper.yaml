# A small stepper robot written from the docs (issue 30): 0.35 kg in all, 42 mm wheels, NEMA 8
# steppers (20 x 20 mm, 200 steps/rev, about 18 mN m holding) behind A4988 drivers at 1/16.
# Units SI; keys are the lab's symbols.
M: 0.30         # kg, chassis, battery, board, two motors
m: 0.025        # kg, one wheel with tyre
r: 0.021        # m, 42 mm wheel
b: 0.05         # m, half the wheel track
l: 0.04         # m, axle to body centre of mass
g: 9.81         # m/s^2
Jxx: 6.1e-4     # kg m^2, box 0.10 m wide, 0.12 m tall, 0.04 m deep, about its centre
Jyy: 4.0e-4     # kg m^2, same box
Jzz: 2.9e-4     # kg m^2, same box
Jwa: 5.5e-6     # kg m^2, m r^2 / 2
Jwd: 2.8e-6     # kg m^2, m r^2 / 4
Jra: 2.0e-7     # kg m^2, NEMA 8 rotor, about 2 g cm^2
Jrd: 0.0        # kg m^2
gamma: 1.0      # direct drive
c_r: 0.0002     # N m s/rad, bearing and motor viscous friction
c_l: 0.0002     # N m s/rad
torque_limit: 0.018  # N m per wheel, the NEMA 8's low-speed torque
sample_time: 0.005   # s, 200 Hz control loop

actuator:
  type: stepper
  steps_per_rev: 200
  microsteps: 16
  max_step_rate: 20000      # microsteps/s (39 rad/s of wheel)
  max_acceleration: 300     # rad/s^2, the command's limit
  pullout_torque:           # [wheel speed rad/s, torque N m]: flat to 300 full steps/s, then ~1/speed
    - [0.0, 0.018]
    - [9.4, 0.018]
    - [20.0, 0.011]
    - [40.0, 0.006]
    - [80.0, 0.0]

# lqr, lqi and mpc weigh the command (rad/s^2) by Bryson's rule at 225 rad/s^2 (0.75 of the limit)
control:
  R: [2.0e-5, 2.0e-5]
