"""The ``animate`` sub-command of ``sumo-branch``: a movie of a recorded episode.

::

    sumo-branch animate RUN_DIR --out episode.gif|mp4 [--episode ID] [--fps N]
                                [--size WxH] [--every K]

``RUN_DIR`` is a ``run --out`` directory (``--episode``: the file prefix, e.g.
``merge_branch_seed0``, needed when it holds several) or a study directory
(``--episode``: the episode id; the episode is run again from its spec).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from . import cli_args

COMMANDS: frozenset[str] = frozenset({"animate"})

_EXIT_ERROR = 1
_EXIT_USAGE = 2


def _size(text: str) -> tuple[int, int]:
    width, sep, height = text.lower().partition("x")
    try:
        size = (int(width), int(height))
    except ValueError:
        size = (0, 0)
    if not sep or min(size) < 64:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, >= 64 each: {text!r}")
    return size


def _fps(text: str) -> float:
    value = cli_args.non_negative_float(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def add_commands(commands: Any) -> None:
    """Add ``animate`` to the ``sumo-branch`` parser."""
    from .animation import DEFAULT_FPS, DEFAULT_SIZE

    animate = commands.add_parser(
        "animate",
        help="a GIF/MP4 of a recorded episode's tree and traffic",
        description=(
            "A movie of an episode, one frame per planning cycle: the tree in an s-t view "
            "beside a top-down view of the network. RUN_DIR is a `run --out` directory or "
            "a study directory (its episode is run again from the stored spec)."
        ),
    )
    animate.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run or study directory")
    animate.add_argument(
        "--out", type=Path, required=True, help="the movie: FILE.gif (Pillow) or FILE.mp4 (ffmpeg)"
    )
    animate.add_argument(
        "--episode",
        metavar="ID",
        help="study: the episode id; run directory: the file prefix (e.g. merge_branch_seed0), "
        "needed when it holds several",
    )
    animate.add_argument(
        "--fps",
        type=_fps,
        default=DEFAULT_FPS,
        help=f"frames per second (default {DEFAULT_FPS:g}: one 0.2 s cycle per frame, real time)",
    )
    animate.add_argument(
        "--size",
        type=_size,
        default=DEFAULT_SIZE,
        metavar="WxH",
        help=f"frame size in pixels (default {DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]})",
    )
    animate.add_argument(
        "--every",
        type=cli_args.positive_int,
        default=1,
        metavar="K",
        help="one frame every K planning cycles (default 1)",
    )


def run(args: argparse.Namespace) -> int:
    """Run ``animate``; returns the exit status."""
    from .animation import AnimationError, animate, writer_for
    from .recorded import RecordingError, is_study_dir, load_run_dir, load_study_episode

    try:
        writer_for(args.out, args.fps)  # a bad format or no ffmpeg: before any work
    except AnimationError as err:
        print(f"sumo-branch: {err}", file=sys.stderr)
        return _EXIT_USAGE
    try:
        if not args.run_dir.is_dir():
            raise RecordingError(f"{args.run_dir} is not a directory")
        if is_study_dir(args.run_dir):
            episode = load_study_episode(args.run_dir, args.episode)
        else:
            episode = load_run_dir(args.run_dir, args.episode)
        frames = animate(episode, args.out, fps=args.fps, size_px=args.size, every=args.every)
    except RecordingError as err:
        print(f"sumo-branch: {err}", file=sys.stderr)
        return _EXIT_USAGE
    except AnimationError as err:
        print(f"sumo-branch: {err}", file=sys.stderr)
        return _EXIT_ERROR
    print(f"wrote {args.out} ({frames} frames, {frames / args.fps:.1f} s at {args.fps:g} fps)")
    return 0
