"""State feedback as C++ Drake systems, for the all-C++ loop."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import AffineSystem, Multiplexer

from twabr_drake.analysis.linear_design import NUM_REFERENCES
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES


def state_feedback_block(design, options=None):
    """u(k) = -K x(k) + N y_r(k) held over each sample: a discrete ``AffineSystem``
    (its state the held torque) behind a ``Multiplexer`` of [state, reference],
    in a Diagram with the ports of ``PolePlacementController``."""
    builder = DiagramBuilder()
    mux = builder.AddNamedSystem("inputs", Multiplexer([NUM_STATES, NUM_REFERENCES]))
    hold = builder.AddNamedSystem("hold", AffineSystem(
        np.zeros((NUM_INPUTS, NUM_INPUTS)), np.hstack([-np.asarray(design.K), np.asarray(design.N)]),
        np.zeros(NUM_INPUTS), np.eye(NUM_INPUTS), np.zeros((NUM_INPUTS, NUM_STATES + NUM_REFERENCES)),
        np.zeros(NUM_INPUTS), design.Ts))
    builder.Connect(mux.get_output_port(), hold.get_input_port())
    builder.ExportInput(mux.get_input_port(0), "state")
    builder.ExportInput(mux.get_input_port(1), "reference")
    builder.ExportOutput(hold.get_output_port(), "torque")
    diagram = builder.Build()
    diagram.set_name("state_feedback")
    return diagram
