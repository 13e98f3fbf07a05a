"""The ``simulate`` subcommand: one closed-loop run from the command line.

``mpc4wis simulate --scenario maze --planner follow --seed 0 [--plant mujoco] [--profile
physical] [-o run.png] [--json]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from mpc4wis.cli.common import (
    FIGURE_SUFFIXES,
    add_planner_arguments,
    add_robot_arguments,
    add_world_arguments,
    check_output,
    check_recording,
    params_from_args,
    robot_from_args,
)
from mpc4wis.model import POLICIES

__all__ = ["register", "simulate_command"]


def register(subparsers: Any) -> None:
    """Add the ``simulate`` sub-command to an ``argparse`` sub-parsers object.

    The parsed namespace carries ``func``: call ``args.func(args)`` to run it; it returns
    the process exit code (0 success, 1 goals not reached, 2 bad input).
    """
    parser = subparsers.add_parser(
        "simulate",
        help="run one closed-loop simulation",
        description=(
            "Run a scenario in closed loop (global planner 1 Hz, local planner, motion "
            "controller 100 Hz, simulated drive) and report the paper's metrics."
        ),
    )
    parser.add_argument(
        "--scenario",
        default="maze",
        help="rectangle, figure-x, figure-8, maze, or the path of a scenario .toml file",
    )
    add_planner_arguments(parser)
    parser.add_argument("--seed", type=int, default=0, help="seed of the run (default 0)")
    parser.add_argument(
        "--policy",
        choices=POLICIES,
        default=None,
        help="the flip manager's policy (default: the planner's)",
    )
    parser.add_argument(
        "--time-limit-s", type=float, default=None, help="override the scenario's time limit"
    )
    parser.add_argument(
        "--plan-rate-hz", type=float, default=5.0, help="local-planner rate (default 5 Hz)"
    )
    parser.add_argument(
        "-o", "--output", type=Path, default=None, help="write a plot of the run (png/svg/pdf)"
    )
    parser.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="RUN.mcap",
        help="write the run as ROS 2 MCAP (a .mcap file, or a rosbag2 bag directory when the "
        "path has no suffix; Foxglove, PlotJuggler, ros2 bag)",
    )
    parser.add_argument(
        "--video",
        type=Path,
        default=None,
        metavar="RUN.mp4",
        help="render the run offscreen with MuJoCo to an MP4 file (EGL or OSMesa; where "
        "neither works, a message and the run's figure beside it instead)",
    )
    parser.add_argument(
        "--video-camera",
        choices=("follow", "overview"),
        default="follow",
        help="a camera following the robot (default) or the whole map from above",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_robot_arguments(parser)
    add_world_arguments(parser)
    parser.set_defaults(func=simulate_command)


def simulate_command(args: argparse.Namespace) -> int:
    """Run the ``simulate`` sub-command; return the exit code."""
    from mpc4wis.sim.runner import run_closed_loop

    check_output(args.output, FIGURE_SUFFIXES, "-o")
    check_recording(args.record, "--record")
    check_output(args.video, (".mp4",), "--video")
    video_problem = _video_problem(args.video)
    robot = robot_from_args(args)
    params = params_from_args(args)
    progress = not (args.json or args.no_progress) and sys.stderr.isatty()
    result = run_closed_loop(
        args.scenario,
        params,
        args.policy,
        args.seed,
        plan_rate_hz=args.plan_rate_hz,
        progress=progress,
        time_limit_s=args.time_limit_s,
        robot=robot,
        plant=args.plant,
        profile=args.profile,
    )
    if args.output is not None:
        _figure(result, args.output)
    video = None
    if args.video is not None:
        video = _video(result, args, video_problem, progress)
    if args.record is not None:
        result.save_mcap(args.record)
    if args.json:
        print(result.to_json())
    else:
        for key, value in result.summary().items():
            text = f"{value:.4g}" if isinstance(value, float) else str(value)
            print(f"{key:>24}: {text}")
        if args.output is not None:
            print(f"{'plot':>24}: {args.output}")
        if args.record is not None:
            print(f"{'recording':>24}: {args.record}")
        if video is not None:
            print(f"{'video' if video.suffix == '.mp4' else 'figure':>24}: {video}")
    return 0 if result.reached else 1


def _figure(result: Any, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.0, 6.5))
    result.plot(ax)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def _video_problem(path: Path | None) -> str | None:
    """Return why no video can be rendered here (None: it can), asked before the run.

    Before the run because MuJoCo chooses its OpenGL backend once, at its first import:
    asking first picks EGL on a headless machine, and a missing backend is said at once.
    """
    if path is None:
        return None
    from mpc4wis.sim.video import prefer_offscreen_gl, video_unavailable_reason

    prefer_offscreen_gl()
    return video_unavailable_reason()


def _video(result: Any, args: argparse.Namespace, problem: str | None, progress: bool) -> Path:
    """Render the run to ``args.video``; where that cannot be, its figure beside it."""
    from mpc4wis.sim.video import VideoSettings, VideoUnavailableError, render_video

    if problem is None:
        try:
            return render_video(
                result,
                args.video,
                VideoSettings(camera=args.video_camera),
                progress=progress,
            )
        except VideoUnavailableError as exc:
            problem = str(exc)
    figure = args.video.with_suffix(".png")
    print(f"mpc4wis simulate: no video: {problem}; the run's figure: {figure}", file=sys.stderr)
    _figure(result, figure)
    return figure
