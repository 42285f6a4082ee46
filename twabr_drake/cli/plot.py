"""``twabr plot``: a run log (of twabr run or simulate), or one over another (issue 20)."""

from __future__ import annotations


def cmd_plot(args):
    from twabr_drake.reporting.identify_plot import plot_command  # matplotlib: only when asked for

    return plot_command(args)


def add_parser(sub, func):
    p = sub.add_parser("plot", help="draw a run log (twabr run --log, simulate --log), or one over another")
    p.add_argument("log", metavar="LOG.csv", help="a log of twabr run --log or twabr simulate --log")
    p.add_argument("--compare", metavar="OTHER.csv", help="another log drawn over it, dashed (e.g. the simulation "
                   "of the same maneuver)")
    p.add_argument("--output", required=True, metavar="FILE.png", help="the figure to write")
    p.add_argument("--title", help="the figure's title (default: the files')")
    p.set_defaults(func=func)
