# BalanceBug: the lab's robot (ESP32, two NEMA 17 pancake steppers in direct drive,
# A4988 drivers, MPU-6050 IMU, 67.4 mm wheels). No official parameter table is
# published: these are estimates from the part list (see the project's
# reference notes, balancebug.md). Replace them with measured values for a real robot.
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
