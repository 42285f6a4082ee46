# NXTway-GS (Y. Yamamoto, "NXTway-GS Model-Based Design", The MathWorks, parameter
# file 2011) mapped to the lab's symbols. Its input is motor voltage; here the input
# is wheel torque, with the back-EMF folded into the viscous damping:
# c_r = c_l = n Kt Kb / Rm + fm = 0.317 * 0.468 / 6.69 + 0.0022.
# Not in the published model: Jwd = Jrd = 0, and Jxx = M L^2 / 3 (Jxx does not
# enter the linear model at theta = 0).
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
c_r: 0.024375784753363228   # N m s/rad, n Kt Kb / Rm + fm
c_l: 0.024375784753363228   # N m s/rad
torque_limit: 0.379  # N m, stall torque Kt * 8 V / Rm at a full 8 V battery
sample_time: 0.004   # s, the published balance loop period

# Gains designed for this robot (the BalanceBug's defaults saturate and fall on a
# 1 m / pi/2 step here), by
#   twabr design --params nxtway_gs --controller pole --auto --maneuver 1,1.5708 --theta0 0.05
# (rounded towards slower); pole and observer both perform that step within the
# torque limit. The two fast poles are the open loop's motor modes, left where they are.
# lqi needs no weights of its own here (its default feedforward none puts no kick
# at a step); lqr: design --auto its weights, or --shape-reference.
control:
  poles: [-1.50606, -2.10850, -2.40977, -3.01222, -95.568367, -254.863376]
  observer_poles: [-40, -44, -48, -52, -56, -60]
  mpc:
    horizon: 100   # samples: 0.4 s at Ts = 4 ms (20 samples see only 80 ms ahead)
    # No traction bound (0.4 mu N = 1.28 N a tyre): with it this MPC lets the tilt reach
    # 0.29 rad early in the 1 m / pi/2 step, beyond what 0.379 N m recovers (falls at 0.77 s);
    # without it the wheels slip (45 mrad of heading on the contact plant) but it balances.
    friction: 0.0
