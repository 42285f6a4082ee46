"""twabr-drake: modeling and control of a two-wheeled auto-balancing robot with Drake.

The package mirrors the lab: ``model`` (parameters, Euler-Lagrange derivation,
the nonlinear ``TwabrPlant``), ``analysis`` (linearization, discretization),
``controllers`` (pole placement, LQR, downward damping, MPC), ``estimation``
(Luenberger observer, Kalman gain), ``simulation`` (closed-loop diagrams) and
``hardware`` (wire protocol, driver, emulator). The command line is ``twabr``.
"""

__version__ = "0.1.0"
