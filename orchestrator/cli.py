"""Command-line interface ``auv-cosim``.

Sub-commands: ``build [--out DIR]`` builds the three FMUs (default ``build/fmus/``);
``validate [DIR]`` prints the fmpy validation of each FMU and exits non-zero on any problem.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import List, Optional

log = logging.getLogger("auv_cosim")


def _cmd_build(args: argparse.Namespace) -> int:
    from fmus.build import build_all

    paths = build_all(Path(args.out))
    for p in paths:
        print(f"built {p}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from fmus.build import BuildError, validate_dir

    try:
        results = validate_dir(Path(args.dir))
    except BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    bad = 0
    for name, problems in results.items():
        if problems:
            bad += 1
            print(f"{name}: {len(problems)} problem(s)")
            for problem in problems:
                print(f"  - {problem}")
        else:
            print(f"{name}: valid (0 problems)")
    return 1 if bad else 0


def make_parser() -> argparse.ArgumentParser:
    """The argument parser of ``auv-cosim``."""
    parser = argparse.ArgumentParser(
        prog="auv-cosim",
        description="ANTSMC AUV target tracking (Cao et al. 2020) as FMI 2.0 co-simulation FMUs")
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("build", help="build the three FMUs")
    p.add_argument("--out", default="build/fmus", help="output folder (default build/fmus)")
    p.set_defaults(func=_cmd_build)
    p = sub.add_parser("validate", help="validate the FMUs of a folder with fmpy")
    p.add_argument("dir", nargs="?", default="build/fmus", help="folder (default build/fmus)")
    p.set_defaults(func=_cmd_validate)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of ``auv-cosim``; returns the exit status."""
    args = make_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
