"""Build the closed-loop block diagram, render it, and run it once.

    python diagrams/closed_loop.py --controller observer --noise --delay --output loop.svg

The wiring itself is ``twabr_drake.simulation.closed_loop.build_closed_loop``:
copy that function to change the diagram. This script shows how to get a
diagram, look at it, and simulate it with Drake's ``Simulator``.
"""

import argparse

import numpy as np
from pydrake.systems.analysis import Simulator

from twabr_drake.model.params import load_params
from twabr_drake.model.plant import set_initial_state
from twabr_drake.model.sensors import SensorNoise
from twabr_drake.simulation.closed_loop import LoopOptions, build_closed_loop, controller_names
from twabr_drake.reporting.render import render_diagram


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
    loop = build_closed_loop(params, options, reference=(1.0, np.pi / 2))
    try:
        print("wrote", render_diagram(loop.diagram, args.output))
    except (ValueError, RuntimeError) as err:
        parser.error(str(err))

    simulator = Simulator(loop.diagram)
    set_initial_state(loop.plant, simulator.get_mutable_context(), [0, 0, 0, 0, 0.1, 0])
    simulator.AdvanceTo(5.0)
    state = loop.plant.GetOutputPort("state").Eval(loop.plant.GetMyContextFromRoot(simulator.get_context()))
    print("state after 5 s [x, v, alpha, alpha_dot, theta, theta_dot]:", np.round(state, 4))
    return state


if __name__ == "__main__":
    main()
