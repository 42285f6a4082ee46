# A hoverboard-wheel robot, written from the docs as an owner would (issue 30): an 8 kg
# body on two 6.5" hoverboard hub motors (0.085 m tyres) on a 36 V (10S) battery, the
# wheel being the motor's rotor (direct drive). Motor constants are typical published
# figures of these 350 W hub motors, not a measurement: K_t = K_b = 0.85 N m/A (about
# 11 rpm/V), R_m = 0.35 ohm (phase to phase, the trapezoidal drive's two windings), so the
# stall torque at 36 V is n K_t V_max / R_m = 87 N m; the drivers limit the current to
# 17.6 A, the 15 N m torque_limit at the wheel.
M: 8.0          # kg, body: frame, battery, boards
m: 2.5          # kg, one hub wheel's rotating part (tyre, rim, magnets)
r: 0.085        # m, 6.5" tyre
b: 0.25         # m, half the wheel track
l: 0.25         # m, axle to body centre of mass
g: 9.81         # m/s^2
Jxx: 0.27       # kg m^2, box 0.4 m wide, 0.5 m tall, 0.15 m deep, about its centre
Jyy: 0.18       # kg m^2, same box
Jzz: 0.12       # kg m^2, same box
Jwa: 0.009      # kg m^2, m r^2 / 2
Jwd: 0.0045     # kg m^2, m r^2 / 4
Jra: 0.0        # kg m^2, the rotor is the wheel (in Jwa)
Jrd: 0.0        # kg m^2
gamma: 1.0      # direct drive
c_r: 0.0        # N m s/rad: the bearing friction is the actuator's (friction:)
c_l: 0.0        # N m s/rad
torque_limit: 15.0  # N m per wheel: the drivers' current limit, 15 / 0.85 = 17.6 A
sample_time: 0.005  # s, 200 Hz balance loop

actuator:
  type: dc_motor
  R_m: 0.35         # ohm
  K_t: 0.85         # N m/A
  K_b: 0.85         # V s/rad
  V_max: 36.0       # V, the battery (the command's limit)
  friction: 0.02    # N m s/rad, bearings
