"""Build ``MyController.fmu`` with pythonfmu and declare its units.

    python examples/my_controller/build.py [--out DIR] [--no-units]

writes ``DIR/MyController.fmu`` (default: ``build/`` next to this file, where
``study.toml`` and ``tune.toml`` look for it). pythonfmu's builder writes no units;
:func:`units.declare_units` adds them afterwards (without them the master still runs the
FMU, with an info line saying that its connected variables declare no unit and are not
checked). Run it in its own process: pythonfmu's builder imports the script.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from units import declare_units  # noqa: E402

UNITS = {  # the contract's units (docs/byo-controller.md)
    "delta": "m", "alpha": "rad", "beta": "rad",
    "chi1": "m/s", "chi2": "m/s", "chi3": "m/s", "u": "m/s", "v": "m/s", "w": "m/s",
    "q": "rad/s", "r": "rad/s", "theta": "rad",
    "tau_u": "N", "tau_q": "N.m", "tau_r": "N.m",
    "delta_0": "m", "k_delta": "1/s", "k_alpha": "1/s", "k_beta": "1/s",
    "tau_u_max": "N", "tau_q_max": "N.m", "tau_r_max": "N.m",
}


def build(out: Path, units: bool = True) -> Path:
    """Build the FMU into ``out`` (with its units unless ``units`` is False); its path."""
    from pythonfmu import FmuBuilder

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = Path(FmuBuilder.build_FMU(HERE / "my_controller.py", dest=out))
    if units:
        declare_units(path, UNITS)
    return path


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Command line: build, print the FMU's path."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=HERE / "build", help="folder of the FMU")
    p.add_argument("--no-units", action="store_true", help="leave pythonfmu's file as it is")
    args = p.parse_args(argv)
    print(build(args.out, units=not args.no_units))
    return 0


if __name__ == "__main__":
    sys.exit(main())
