"""What the commands share on the command line: the usage error, the common options, the
parsers of ``--frames`` and ``--scale``, and the one-line error report."""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys

from simcore.scene import SCALE_RANGE

PROGRESS = ("bar", "json", "none")


class UsageError(ValueError):
    """Bad input on the command line or in a file it names: one line, exit status 2."""


def usage_errors(*kinds: type[BaseException]):
    """Decorate a command's ``run``: the exceptions ``kinds`` mean bad input, reported as a
    UsageError of their first line."""

    def wrap(run):
        @functools.wraps(run)
        def checked(args):
            try:
                return run(args)
            except UsageError:
                raise
            except kinds as exc:
                raise UsageError(str(exc).splitlines()[0]) from None

        return checked

    return wrap


def parse_frames(text: str) -> tuple[int, int]:
    """``N`` -> frames 1..N; ``A-B`` -> frames A..B (1 <= A <= B)."""
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", text)
    if not m:
        raise UsageError(f"--frames: expected N or A-B (frames are 1-based); got {text!r}")
    a, b = (1, int(m[1])) if m[2] is None else (int(m[1]), int(m[2]))
    if not 1 <= a <= b:
        raise UsageError(f"--frames: need 1 <= A <= B; got {text!r}")
    return a, b


def frames_of(args) -> tuple[int, int] | None:
    return parse_frames(args.frames) if args.frames is not None else None


def parse_scale(text: str) -> float:
    """``--scale``'s number; the range is load_scene's to check (one message for both)."""
    try:
        return float(text)
    except ValueError:
        lo, hi = SCALE_RANGE
        raise UsageError(f"--scale: not a number; allowed: {lo:g} <= scale <= {hi:g}; got: {text!r}") from None


def add_allow_outside(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--allow-outside-paths", action="store_true",
                        help="let the scene's mesh paths point outside the scene file's folder")


def add_scale(parser: argparse.ArgumentParser) -> None:
    lo, hi = SCALE_RANGE
    parser.add_argument("--scale", default="1", metavar="S",
                        help=f"multiply [domain] resolution by S ({lo:g} <= S <= {hi:g}): cells per axis x S, "
                             "particles about x S^3, the same look (docs/scene-format.md)")


def report_error(message: str, progress: str = "bar") -> None:
    """``error: MESSAGE`` on stderr; with ``--progress json`` also an error event on stdout."""
    if progress == "json":
        print(json.dumps({"event": "error", "message": message}), flush=True)
    print(f"error: {message}", file=sys.stderr)
