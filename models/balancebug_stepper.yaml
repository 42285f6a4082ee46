# BalanceBug with its stepper motors modelled (the lab's robot as built: two NEMA 17
# steppers in direct drive behind A4988 drivers at 1/16 microstepping). The physical
# keys are models/balancebug.yaml's (estimates from the part list, see balancebug.md);
# the actuator: section says the wheels are driven by step rates, so the controller's
# command is the wheel's angular acceleration relative to the body (rad/s^2), integrated
# by the step generator, and the torque the motor must give is checked against its
# pull-out curve.
# Units SI; keys are the lab's symbols.
M: 1.2          # kg, chassis, battery, boards, two motors
m: 0.05         # kg, one wheel with tyre
r: 0.0337       # m, 67.4 mm wheel
b: 0.085        # m, half the wheel track
l: 0.10         # m, axle to body centre of mass
g: 9.81         # m/s^2
Jxx: 0.0091     # kg m^2, box 0.17 m wide, 0.25 m tall, 0.06 m deep, about its centre
Jyy: 0.0066     # kg m^2, same box
Jzz: 0.0033     # kg m^2, same box
Jwa: 2.84e-5    # kg m^2, m r^2 / 2
Jwd: 1.42e-5    # kg m^2, m r^2 / 4
Jra: 3.5e-6     # kg m^2, NEMA 17 pancake rotor, about 35 g cm^2
Jrd: 0.0        # kg m^2, negligible
gamma: 1.0      # direct drive
c_r: 0.002      # N m s/rad, bearing and motor viscous friction
c_l: 0.002      # N m s/rad
torque_limit: 0.4   # N m per wheel, pancake stepper at low speed
sample_time: 0.01   # s, 100 Hz control loop

actuator:
  type: stepper
  steps_per_rev: 200        # 1.8 degree hybrid stepper (NEMA 17)
  microsteps: 16            # A4988 with MS1 = MS2 = MS3 high
  max_step_rate: 20000      # microsteps/s the ESP32's step timer issues (39 rad/s of wheel)
  max_acceleration: 400     # rad/s^2, the command's limit (the step generator's ramp, 13 m/s^2 at the tyre)
  # Pull-out torque-speed curve, [wheel speed rad/s, torque N m], linearly interpolated.
  # An estimate, not a datasheet: it starts at the robot's 0.4 N m torque limit (the
  # table's "pancake stepper at low speed", balancebug.md), stays flat to 300 full
  # steps/s (9.4 rad/s) and then falls as the winding current cannot follow the phase
  # rate (torque about inversely proportional to speed, the constant-power shape of the
  # pull-out curves in NEMA 17 datasheets at a 12 V supply), reaching 0 at 150 rad/s.
  # Replace it with the curve of the robot's motor, driver and supply voltage.
  pullout_torque:
    - [0.0, 0.40]
    - [9.4, 0.40]
    - [20.0, 0.26]
    - [40.0, 0.15]
    - [80.0, 0.07]
    - [150.0, 0.0]

# lqr, lqi and mpc weigh the command (rad/s^2) by Bryson's rule at 300 rad/s^2, about the
# wheel acceleration the low-speed pull-out torque allows with the body upright.
control:
  R: [1.1e-5, 1.1e-5]
