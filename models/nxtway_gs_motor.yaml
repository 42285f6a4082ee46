# NXTway-GS (Y. Yamamoto, "NXTway-GS Model-Based Design", The MathWorks, parameter
# file 2011) with its DC motors modelled: the controller's command is the motor voltage
# (PWM over the battery), as in Yamamoto's model; the back-EMF is the motor's, not a
# damping of the plant (models/nxtway_gs.yaml folds it into c_r, c_l instead).
# Not in the published model: Jwd = Jrd = 0, and Jxx = M L^2 / 3 (Jxx does not
# enter the linear model at theta = 0). Yamamoto's rotor turns relative to the body:
# use --rotor relative to reproduce his model (tests/test_actuators.py).
M: 0.6              # kg, body mass
m: 0.03             # kg, wheel mass (each)
r: 0.04             # m, wheel radius R
b: 0.07             # m, W / 2 with body width W = 0.14
l: 0.072            # m, L = H / 2
g: 9.81             # m/s^2
Jxx: 1.0368e-3      # kg m^2, M L^2 / 3 (not published)
Jyy: 1.0368e-3      # kg m^2, Jpsi = M L^2 / 3
Jzz: 1.06e-3        # kg m^2, Jphi = M (W^2 + D^2) / 12
Jwa: 2.4e-5         # kg m^2, Jw = m R^2 / 2
Jwd: 0.0            # kg m^2, not in the published model
Jra: 1.0e-5         # kg m^2, DC motor rotor inertia Jm
Jrd: 0.0            # kg m^2, not in the published model
gamma: 1.0          # gear ratio n = 1
c_r: 0.0            # N m s/rad: the body-motor friction fm is the actuator's (friction:)
c_l: 0.0            # N m s/rad
torque_limit: 0.379  # N m, the current limit at the wheel: the stall current at 8 V (Kt * 8 V / Rm; acts when braking)
sample_time: 0.004   # s, the published balance loop period

actuator:
  type: dc_motor
  R_m: 6.69         # ohm, Rm
  K_t: 0.317        # N m/A, Kt
  K_b: 0.468        # V s/rad, Kb
  V_max: 8.0        # V, a full battery (the 8 V behind nxtway_gs.yaml's torque limit)
  gear_ratio: 1.0   # n (the NXT motor's gear is inside; its constants are at the output)
  friction: 0.0022  # N m s/rad, fm, body-motor friction
  L_m: 0.0          # H, not in the published model

# Gains designed for this robot (the BalanceBug's defaults saturate and fall on a
# 1 m / pi/2 step here), by
#   twabr design --params nxtway_gs --controller pole --auto --maneuver 1,1.5708 --theta0 0.05
# (rounded towards slower); pole and observer both perform that step within the
# torque limit. The two fast poles are the open loop's motor modes, left where they are.
# lqi needs no weights of its own here (its default feedforward none puts no kick
# at a step); lqr: design --auto its weights, or --shape-reference.
# The voltage model has the torque model's A (the back-EMF is its damping) and B scaled
# by n Kt / Rm, so these poles give the torque robot's closed loop; lqr, lqi and mpc weigh
# the command by Bryson's rule at the battery voltage, R = 1 / V_max^2 (1/V^2).
control:
  R: [0.015625, 0.015625]
  poles: [-1.50606, -2.10850, -2.40977, -3.01222, -95.568367, -254.863376]
  observer_poles: [-40, -44, -48, -52, -56, -60]
  mpc:
    horizon: 100   # samples: 0.4 s at Ts = 4 ms (20 samples see only 80 ms ahead)
    # No traction bound (0.4 mu N = 1.28 N a tyre): with it this MPC lets the tilt reach
    # 0.29 rad early in the 1 m / pi/2 step, beyond what 0.379 N m recovers (falls at 0.77 s);
    # without it the wheels slip (45 mrad of heading on the contact plant) but it balances.
    friction: 0.0
