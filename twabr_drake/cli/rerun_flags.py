"""``--rerun`` and ``--rerun-save FILE.rrd`` of ``twabr simulate`` and ``twabr run`` (issue 20)."""

from __future__ import annotations


def add_rerun_args(p):
    p.add_argument("--rerun", action="store_true", help="stream every control sample (states, estimate, "
                   "measurements, torques, reference, link timing, 3-D pose) to a spawned Rerun viewer")
    p.add_argument("--rerun-save", metavar="FILE.rrd", help="record the same to a Rerun file (open it with "
                   "`rerun FILE.rrd`; read it back with rerun.chunk.RrdReader)")


def rerun_view(args, params, status_names=None):
    """(recording, visualize callback) for the flags, or (None, None)."""
    if not (getattr(args, "rerun", False) or getattr(args, "rerun_save", None)):
        return None, None
    from twabr_drake.hardware.telemetry import open_recording, telemetry_view  # rerun: only when asked for

    recording = open_recording(spawn=args.rerun, save=args.rerun_save)
    return recording, telemetry_view(recording, params, status_names)


def close_recording(recording):
    if recording is not None:
        recording.flush()
        recording.disconnect()


def combine_views(*views):
    """One ``visualize`` callback calling each given (None ones skipped)."""
    views = [v for v in views if v is not None]
    if not views:
        return None
    if len(views) == 1:
        return views[0]

    def both(builder, pose_port, state_port, ports=None):
        for v in views:
            if getattr(v, "wants_ports", False):
                v(builder, pose_port, state_port, ports=ports)
            else:
                v(builder, pose_port, state_port)

    both.wants_ports = True
    return both
