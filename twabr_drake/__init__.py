"""twabr-drake: modeling and control of a two-wheeled auto-balancing robot with Drake.

``import twabr_drake as tw`` gives what a script needs::

    robot = tw.load_robot("nxtway_gs")              # a robot file (or a packaged robot's name)
    options = tw.options_from_files(robot, gains="g.yaml")  # + a gains file (its controller)
    loop = tw.build_closed_loop(robot.params, options, reference=(1.0, 1.5708))
    run = tw.simulate_closed_loop(robot.params, options, theta0=0.1, reference=(1.0, 0.0))

The package, by layer (each imports only those above it):

- ``model``: robot files, the Euler-Lagrange derivation, the nonlinear plant
  ``TwabrPlant``, sensors, the URDF and the contact plant;
- ``analysis``: ``linearize``, ``discretize``, ``LinearModel`` (A, B, A_d, B_d, C, Ts),
  the linear-design helpers (``linear_design``: place, N, controllability), margins;
- ``estimation``: the Luenberger / Kalman observer;
- ``controllers``: the registry (``registry``) and one folder per controller
  (``pole``, ``observer``, ``lqr``, ``lqi``, ``mpc``; ``downward``), each with its
  design, its Drake system and its typed settings; ``options`` (``LoopOptions``);
- ``simulation``: the one wiring of the loop (``wiring``), the Python and the
  all-C++ loops, metrics, reference plans, run logs;
- ``reporting``: figures, the analyze page, the 3-D animation;
- ``studies``: robustness (Monte Carlo, region of attraction), ``design --auto``;
- ``hardware``: the wire protocol, the driver, the emulator, ``twabr run``;
- ``cli``: the ``twabr`` command, one module per command.

Names are imported on first use, so ``import twabr_drake`` stays fast.
"""

import importlib

__version__ = "0.1.0"

_API = {
    "load_robot": ("twabr_drake.controllers.control_section", "load_robot"),
    "load_gains": ("twabr_drake.controllers.control_section", "load_gains"),
    "ControlSettings": ("twabr_drake.controllers.settings", "ControlSettings"),
    "LoopOptions": ("twabr_drake.controllers.options", "LoopOptions"),
    "loop_options": ("twabr_drake.controllers.options", "loop_options"),
    "control_section": ("twabr_drake.controllers.options", "control_section"),
    "options_from_files": ("twabr_drake.api", "options_from_files"),
    "controller_names": ("twabr_drake.controllers.registry", "controller_names"),
    "get_controller": ("twabr_drake.controllers.registry", "get_controller"),
    "register": ("twabr_drake.controllers.registry", "register"),
    "ControllerSpec": ("twabr_drake.controllers.registry", "ControllerSpec"),
    "design": ("twabr_drake.controllers.design", "design"),
    "Design": ("twabr_drake.controllers.design", "Design"),
    "build_closed_loop": ("twabr_drake.simulation.closed_loop", "build_closed_loop"),
    "simulate_closed_loop": ("twabr_drake.simulation.closed_loop", "simulate_closed_loop"),
    "wire_loop": ("twabr_drake.simulation.wiring", "wire_loop"),
    "LoopParts": ("twabr_drake.simulation.wiring", "LoopParts"),
    "analyze": ("twabr_drake.simulation.analyze", "analyze_closed_loop"),
    "linearize": ("twabr_drake.analysis.linearize", "linearize"),
    "discretize": ("twabr_drake.analysis.discretize", "discretize"),
    "linear_model": ("twabr_drake.analysis.linear_model", "linear_model"),
    "LinearModel": ("twabr_drake.analysis.linear_model", "LinearModel"),
    "robustness": ("twabr_drake.api", "robustness"),
    "set_initial_state": ("twabr_drake.model.plant", "set_initial_state"),
    "TwabrPlant": ("twabr_drake.model.plant", "TwabrPlant"),
}

__all__ = sorted(_API)


def __getattr__(name):
    if name not in _API:
        raise AttributeError(f"module 'twabr_drake' has no attribute {name!r}")
    module, attr = _API[name]
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_API))
