"""Command-line interface ``auv-cosim``.

Sub-commands: ``build [--out DIR]`` builds the three FMUs (default ``build/fmus/``);
``validate [DIR]`` prints the fmpy validation of each FMU and exits non-zero on any problem;
``run [SCENARIO]`` runs a scenario (default: the paper's case) and writes results, summary and
figures; ``export [SCENARIO] --format ssp|osp`` writes it for libcosim and other tools;
``plot DIR`` redraws the figures of a results folder.

Exit statuses (docs/verdicts.md): 0 success (for ``run``: completed and the verdict is
``tracked``, or there was nothing to judge); 1 the run failed (an FMU error; also a failed
build or an invalid FMU); 2 bad input (scenario, results folder, export target); 3 the run
completed but its verdict is not ``tracked`` (not settled, lost, diverged); 130 interrupted
(Ctrl-C).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import List, Optional

log = logging.getLogger("auv_cosim")

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_NOT_TRACKED = 3
EXIT_INTERRUPTED = 130


def _cmd_build(args: argparse.Namespace) -> int:
    from fmus.build import build_all

    paths = build_all(Path(args.out))
    for p in paths:
        print(f"built {p}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from fmus.build import validate_dir

    results = validate_dir(Path(args.dir))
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


def _ensure_fmus(fmu_dir: Path) -> None:
    from fmus.build import build_all, is_stale

    if is_stale(fmu_dir):
        print(f"building the FMUs into {fmu_dir} (missing or stale) ...", file=sys.stderr)
        build_all(fmu_dir)  # a BuildError is reported by main()


def _print_metrics(summary: dict) -> None:
    m = summary.get("metrics") or {}
    print(f"status: {summary['status']}; {summary['steps']} steps, "
          f"{summary['simulated_time']:.6g} s simulated in {summary['wall_time']:.3g} s "
          f"(real-time factor {summary['real_time_factor'] or 0:.3g})")
    if not m:
        return
    st = m["settling_time"]
    print(f"settling time (|delta-delta_0| <= {m['band']['delta_minus_delta0']} m, |alpha|, "
          f"|beta| <= {m['band']['alpha']} rad): "
          + ("never" if st is None else f"{st:.2f} s"))
    after = next(k for k in m if k.startswith("max_after_") and k != "max_after_settling")
    rows = [("|delta - delta_0| [m]", "delta_minus_delta0"), ("|alpha| [rad]", "alpha"),
            ("|beta| [rad]", "beta")]
    print(f"{'error':24s} {'max after settling':>20s} {after.replace('_', ' '):>20s} "
          f"{'IAE':>12s}")
    for label, key in rows:
        def fmt(x):
            return "-" if x is None else f"{x:.3e}"
        print(f"{label:24s} {fmt(m['max_after_settling'][key]):>20s} "
              f"{fmt(m[after][key]):>20s} {m['iae'][key]:12.4g}")
    mean_key = next(k for k in next(iter(m["controls"].values())) if k.startswith("mean_abs"))
    print(f"{'control':8s} {'max |.|':>12s} {'RMS':>12s} {'energy':>12s} "
          f"{mean_key.replace('_', ' '):>22s}")
    for name, c in m["controls"].items():
        mean = "-" if c[mean_key] is None else f"{c[mean_key]:.4g}"
        print(f"{name:8s} {c['max_abs']:12.4g} {c['rms']:12.4g} {c['energy']:12.4g} "
              f"{mean:>22s}")


def _verdict_line(summary: Optional[dict]) -> str:
    """``verdict: <verdict> (<reason>)`` from a summary (``verdict: none (...)`` if absent)."""
    v = (summary or {}).get("verdict")
    if not v:
        return "verdict: none (no tracking signals to judge)"
    return f"verdict: {v['verdict']} ({v['reason']})"


def exit_status(summary: dict) -> int:
    """Exit status of ``auv-cosim run`` from a run's summary (see the module notes).

    Failed: :data:`EXIT_FAILED`; interrupted: :data:`EXIT_INTERRUPTED`; completed:
    :data:`EXIT_OK` if the verdict is ``tracked`` (or there is none, nothing to judge),
    :data:`EXIT_NOT_TRACKED` otherwise.
    """
    status = summary.get("status")
    if status == "interrupted":
        return EXIT_INTERRUPTED
    if status != "completed":
        return EXIT_FAILED
    verdict = summary.get("verdict")
    return EXIT_OK if verdict is None or verdict["verdict"] == "tracked" else EXIT_NOT_TRACKED


def _read_summary(out: Path) -> Optional[dict]:
    import json

    try:
        return json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return None


def _cmd_run(args: argparse.Namespace) -> int:
    from orchestrator.master import MasterError
    from orchestrator.run import run_scenario
    from orchestrator.scenario import load_scenario

    overrides = {"step": args.step, "stop": args.stop, "scheme": args.scheme}
    scenario = load_scenario(args.scenario, overrides)
    fmu_dir = Path(args.fmu_dir)
    if not args.no_build:
        _ensure_fmus(fmu_dir)
    out = Path(args.out) if args.out else Path("results") / scenario.name
    try:
        result = run_scenario(scenario, out, fmu_dir, progress=not args.quiet,
                              figures=not args.no_figures)
    except MasterError as exc:
        print(f"error: the run failed: {exc}", file=sys.stderr)
        print(_verdict_line(_read_summary(out)))
        print(f"partial results and summary.json are in {out}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"interrupted; partial results and summary.json are in {out}", file=sys.stderr)
        print(_verdict_line(_read_summary(out)))
        return EXIT_INTERRUPTED
    _print_metrics(result.summary)
    print(_verdict_line(result.summary))
    print(f"results in {out}/ (results.csv, summary.json"
          + ("" if args.no_figures else ", figures/") + ")")
    return exit_status(result.summary)


def _cmd_export(args: argparse.Namespace) -> int:
    from orchestrator.export import export
    from orchestrator.scenario import load_scenario

    scenario = load_scenario(args.scenario, {"scheme": args.scheme, "step": args.step,
                                             "stop": args.stop})
    fmu_dir = Path(args.fmu_dir)
    if not args.no_build:
        _ensure_fmus(fmu_dir)
    default = Path("build") / "export" / (f"{scenario.name}.ssp" if args.format == "ssp"
                                          else f"{scenario.name}_osp")
    path = export(scenario, args.format, Path(args.out) if args.out else default, fmu_dir,
                  force=args.force)
    print(f"wrote {path}")
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from orchestrator.plots import plot_results

    paths = plot_results(Path(args.dir))
    for p in paths:
        print(f"wrote {p}")
    return 0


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
    p = sub.add_parser("run", help="run a scenario through the FMUs (default: the paper's case)")
    p.add_argument("scenario", nargs="?", default="paper",
                   help="scenario file, or the name of a bundled one (default: paper)")
    p.add_argument("--out", help="results folder (default results/<scenario name>)")
    p.add_argument("--step", type=float, help="communication step [s] (overrides the file)")
    p.add_argument("--stop", type=float, help="stop time [s] (overrides the file)")
    p.add_argument("--scheme", choices=["gs", "jacobi"], help="coupling scheme")
    p.add_argument("--fmu-dir", default="build/fmus", help="folder of the built FMUs")
    p.add_argument("--no-build", action="store_true", help="do not (re)build stale FMUs")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("export", help="write a scenario as SSP or OSP (libcosim, OMSimulator)")
    p.add_argument("scenario", nargs="?", default="paper",
                   help="scenario file, or the name of a bundled one (default: paper)")
    p.add_argument("--format", choices=["ssp", "osp"], required=True, help="target format")
    p.add_argument("--out", help="the .ssp file or the OSP folder (default build/export/...)")
    p.add_argument("--scheme", choices=["gs", "jacobi"],
                   help="coupling scheme (both formats carry only jacobi)")
    p.add_argument("--step", type=float, help="communication step [s]")
    p.add_argument("--stop", type=float, help="stop time [s]")
    p.add_argument("--fmu-dir", default="build/fmus", help="folder of the built FMUs")
    p.add_argument("--no-build", action="store_true", help="do not (re)build stale FMUs")
    p.add_argument("--force", action="store_true", help="overwrite an existing target")
    p.set_defaults(func=_cmd_export)
    p = sub.add_parser("plot", help="redraw the figures of a results folder")
    p.add_argument("dir", help="results folder (with results.csv)")
    p.set_defaults(func=_cmd_plot)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of ``auv-cosim``; returns the exit status."""
    from fmus.build import BuildError
    from orchestrator.export import ExportError
    from orchestrator.plots import ResultsError
    from orchestrator.scenario import ScenarioError

    args = make_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except BuildError as exc:  # the FMUs could not be built or found
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except (ScenarioError, ExportError, ResultsError) as exc:  # bad input, named in the text
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
