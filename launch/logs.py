"""``zfleet logs RUN [NAME] [-f]``: the per-process logs of a run folder.

``zfleet run`` copies each child's output into ``<run>/logs/<name>.log`` (launch/launcher.py)
while the console keeps the prefixed, interleaved view. With no NAME the verb lists the logs;
with one it prints it, ``-f`` following it as it grows (until the run's world is done, or
Ctrl-C).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from zfleet.middleware.fleet.exitcodes import ExitCode

from .errors import UsageError
from .launcher import LOG_DIR


def log_files(run_dir: Path) -> dict[str, Path]:
    """Process name -> its log file, for a run folder (UsageError naming it if none)."""
    folder = run_dir / LOG_DIR
    if not run_dir.is_dir():
        raise UsageError(f"zfleet logs: {str(run_dir)!r} is not a run folder")
    if not folder.is_dir():
        raise UsageError(
            f"zfleet logs: {str(run_dir)!r} has no {LOG_DIR}/ folder "
            f"(runs before logs were kept, or not a zfleet run)"
        )
    return {p.stem: p for p in sorted(folder.glob("*.log"))}


def _follow(path: Path, stop_after_idle: float | None) -> None:
    with open(path, "rb") as f:
        idle = 0.0
        while True:
            chunk = f.read()
            if chunk:
                sys.stdout.write(chunk.decode(errors="replace"))
                sys.stdout.flush()
                idle = 0.0
                continue
            if stop_after_idle is not None and idle >= stop_after_idle:
                return
            time.sleep(0.2)
            idle += 0.2


def cmd_logs(args: argparse.Namespace) -> int:
    files = log_files(Path(args.run))
    if not args.name:
        for name, path in files.items():
            print(f"{name:<16} {path.stat().st_size:>9} B  {path}")
        return ExitCode.OK
    if args.name not in files:
        known = ", ".join(files) or "none"
        raise UsageError(f"zfleet logs: no log {args.name!r} in {args.run} (have: {known})")
    try:
        if args.follow:
            _follow(files[args.name], args.idle or None)
        else:
            sys.stdout.write(files[args.name].read_text(errors="replace"))
    except KeyboardInterrupt:
        pass
    return ExitCode.OK


def add_parser(subparsers: Any) -> None:
    """Add ``zfleet logs``."""
    p = subparsers.add_parser(
        "logs",
        help="list or print the per-process logs of a run",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("run", metavar="RUN", help="run folder (runs/<name>-<timestamp>)")
    p.add_argument(
        "name",
        nargs="?",
        metavar="NAME",
        help="process name (world, auv1, agents-0, ...); none: list the logs",
    )
    p.add_argument("-f", "--follow", action="store_true", help="keep printing as it grows")
    p.add_argument(
        "--idle",
        type=float,
        default=0.0,
        metavar="S",
        help="with -f: stop after S seconds without new lines (0: never)",
    )
    p.set_defaults(func=cmd_logs)
