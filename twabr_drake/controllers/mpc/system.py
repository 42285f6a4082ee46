"""``MpcController``: the constrained MPC as a discrete Drake system."""

from __future__ import annotations

import collections

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from twabr_drake.analysis.discretize import check_sample_time
from twabr_drake.analysis.linear_design import NUM_REFERENCES
from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.mpc.problem import MpcProblem, MpcSettings, make_problem
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES

# The ``status`` port: [solver status code, iterations, solve time (s),
# fallback used (0/1), largest state-bound slack].
STATUS_NAMES = ("status", "iterations", "solve_time", "fallback", "max_slack")
STATUS, ITERATIONS, SOLVE_TIME, FALLBACK, MAX_SLACK = range(len(STATUS_NAMES))
HISTORY_SAMPLES = 360_000  # one hour at 100 Hz


class MpcController(LeafSystem):
    """Solves the MPC QP every Ts and holds its first input on ``torque``.

    Inputs ``state`` (plant state or observer estimate) and ``reference``
    [x_r, alpha_r]; outputs ``torque`` and ``status`` (see ``STATUS_NAMES``).
    On a solver failure or time-out it holds the LQR input clipped to the
    torque limit, and says so on ``status``; it never outputs NaN.

    The OSQP workspace (warm start) lives in the ``MpcProblem``, outside the
    context: use one controller per simulation.
    """

    def __init__(self, problem: MpcProblem, Ts: float):
        super().__init__()
        self.problem = problem
        self.Ts = check_sample_time(Ts)
        self._state_port = self.DeclareVectorInputPort("state", NUM_STATES)
        self._reference_port = self.DeclareVectorInputPort("reference", NUM_REFERENCES)
        self._u = self.DeclareDiscreteState(BasicVector(np.zeros(NUM_INPUTS)))
        self._status = self.DeclareDiscreteState(BasicVector(np.zeros(len(STATUS_NAMES))))
        self.DeclarePeriodicDiscreteUpdateEvent(self.Ts, 0.0, self.UpdateTorque)
        self.DeclareStateOutputPort("torque", self._u)
        self.DeclareStateOutputPort("status", self._status)
        # The last samples' MpcSolutions, for the run's summary (bounded for long runs).
        self.history = collections.deque(maxlen=HISTORY_SAMPLES)

    def UpdateTorque(self, context, discrete_state):
        x = self._state_port.Eval(context)
        y_r = self._reference_port.Eval(context)
        sol = self.problem.solve(x, y_r)
        self.history.append(sol)
        discrete_state.set_value(self._u, sol.u)
        discrete_state.set_value(self._status, [sol.status, sol.iterations, sol.solve_time, float(sol.fallback),
                                                sol.max_slack])

    def summary(self) -> dict:
        """Solve-time figures of the samples so far, at most the last
        ``HISTORY_SAMPLES`` (the ``twabr simulate`` JSON keys)."""
        if not self.history:
            return {}
        times = np.array([s.solve_time for s in self.history])
        return {
            "mpc_solve_time_median_s": float(np.median(times)),
            "mpc_solve_time_max_s": float(np.max(times)),
            "mpc_iterations_median": float(np.median([s.iterations for s in self.history])),
            "mpc_fallbacks": int(sum(s.fallback for s in self.history)),
            "mpc_max_slack": float(max(s.max_slack for s in self.history)),
            "mpc_horizon": self.problem.settings.horizon,
            "mpc_backend": self.problem.backend,
        }


def make_mpc_controller(params, design, settings: MpcSettings | None = None, rotor: str = "lab",
                        actuator=None) -> MpcController:
    """An MpcController for a loop design (A_d, B_d, Ts; A, B for the traction bound)
    and its MpcSettings: the backend's QP, with the wheels' traction bound unless
    ``settings.friction`` is 0. ``actuator`` (an ``ActuatorConfig``, None: ideal torque):
    the input bound is its ``command_limit`` and the traction bound maps its command
    to the wheel torque (:func:`twabr_drake.model.actuators.linear.torque_map`)."""
    settings = settings or MpcSettings()
    traction = None
    if settings.friction > 0:
        from twabr_drake.model.actuators.linear import torque_map  # only with the traction bound
        from twabr_drake.model.traction import traction_bound  # start-up: only when an MPC controller is built

        model = getattr(design, "model", None)
        A, B = (model.A, model.B) if model is not None and model.A is not None else linearize(params, rotor=rotor,
                                                                                          actuator=actuator)
        traction = traction_bound(params, A, B, rotor, friction=settings.friction,
                                  torque_map=torque_map(params, actuator, rotor))
    limit = params.torque_limit if actuator is None else actuator.command_limit(params)
    problem = make_problem(design.A_d, design.B_d, limit, settings, traction=traction)
    return MpcController(problem, design.Ts)
