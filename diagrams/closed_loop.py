"""Build the closed-loop block diagram, render it, and run it once.

    python diagrams/closed_loop.py --controller observer --noise --delay --output loop.png

The wiring itself is ``twabr_drake.simulation.wiring.wire_loop`` (what
``build_closed_loop`` uses, before it adds loggers and exports the logged
signals): copy this script to change the diagram. It shows how to get a
diagram, look at it, and simulate it with Drake's ``Simulator``. The picture is
the loop as wired, with no loggers and no exported outputs, laid out top to
bottom so that it stays readable at most ``MAX_WIDTH_PX`` wide.
"""

import argparse

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from twabr_drake.controllers.design import design
from twabr_drake.model.params import load_params
from twabr_drake.model.plant import set_initial_state
from twabr_drake.model.sensors import SensorNoise
from twabr_drake.reporting.render import render_diagram
from twabr_drake.simulation.closed_loop import LoopOptions, controller_names, loop_parts
from twabr_drake.simulation.wiring import wire_loop

REFERENCE = (1.0, np.pi / 2)  # x_r (m), alpha_r (rad)
THETA0 = 0.1  # rad, the initial tilt
DURATION = 5.0  # s
MAX_WIDTH_PX = 1600  # the PNG's width limit (Graphviz scales a wider layout down to it)


def build_loop(params, options):
    """The loop as wired, fed a constant reference: (diagram, plant)."""
    builder = DiagramBuilder()
    ports = wire_loop(builder, loop_parts(params, options, design(params, options)))
    reference = builder.AddNamedSystem("reference", ConstantVectorSource(np.asarray(REFERENCE)))
    builder.Connect(reference.get_output_port(), ports.reference)
    diagram = builder.Build()
    diagram.set_name("twabr_closed_loop")
    return diagram, ports.plant


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", choices=controller_names(), default="observer")
    parser.add_argument("--params", help="robot parameter YAML")
    parser.add_argument("--noise", action="store_true")
    parser.add_argument("--delay", action="store_true")
    parser.add_argument("--output", default="closed_loop.svg", help=".svg, .png, .pdf or .dot")
    args = parser.parse_args(argv)

    params = load_params(args.params)
    options = LoopOptions(controller=args.controller, noise=SensorNoise() if args.noise else None,
                          delay=args.delay)
    diagram, plant = build_loop(params, options)
    try:
        print("wrote", render_diagram(diagram, args.output, rankdir="TB", max_width_px=MAX_WIDTH_PX))
    except (ValueError, RuntimeError) as err:
        parser.error(str(err))

    simulator = Simulator(diagram)
    set_initial_state(plant, simulator.get_mutable_context(), [0, 0, 0, 0, THETA0, 0])
    simulator.AdvanceTo(DURATION)
    state = plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(simulator.get_context()))
    print(f"state after {DURATION:g} s [x, v, alpha, alpha_dot, theta, theta_dot]:", np.round(state, 4))
    return state


if __name__ == "__main__":
    main()
