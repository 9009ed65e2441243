"""Run an exported system (SSP or OSP) in libcosim through libcosimpy, and record outputs.

libcosim (DNV's Open Simulation Platform) is a C++ co-simulation engine built on the FMI
Library; its fixed-step algorithm steps all simulators, then transfers the outputs to the
connected inputs (Jacobi). Times are integer nanoseconds. libcosimpy is optional
(``pip install libcosimpy``); :func:`available` tells whether it imports.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional, Sequence

from orchestrator.core.errors import AuvCosimError
from orchestrator.interop.sampled import REPORT_COLUMNS, SampledRun, report_line

NS_PER_S = 1_000_000_000


class LibcosimError(AuvCosimError, RuntimeError):
    """libcosim could not load or run the system (names the file and the call)."""


def available() -> bool:
    """True if libcosimpy imports on this machine."""
    try:
        import libcosimpy.CosimExecution  # noqa: F401
    except Exception:  # noqa: BLE001 - any import failure means: not available
        return False
    return True


def to_ns(seconds: float) -> int:
    """Seconds to libcosim's integer nanoseconds (rounded, so 0.01 s is 10_000_000 ns)."""
    return int(round(seconds * NS_PER_S))


def run_libcosim(path: Path, stop: float, step: float, variables: Sequence[str],
                 pass_step_size: bool = False, record: bool = True,
                 scenario: Optional[Path] = None) -> SampledRun:
    """Load ``path`` (``.ssp`` file or OSP folder) in libcosim and simulate to ``stop``.

    Parameters
    ----------
    path : Path
        An exported ``.ssp`` or a folder with ``OspSystemStructure.xml``.
    stop : float
        Stop time [s].
    step : float
        The system's base step [s] (sizes the sample buffers).
    variables : sequence of str
        ``instance.variable`` Real outputs to record at every step.
    pass_step_size : bool
        Also pass ``step`` to ``from_ssp_file`` (needed when the SSP has no OSP annotation).
    record : bool
        Record the variables (False: only time the run, as the benchmark does).
    scenario : Path, optional
        A libcosim scenario file (the export's ``*_scenario.json``: the scenario events),
        loaded into a scenario manager before the run.

    Raises
    ------
    LibcosimError
        If the system cannot be loaded or a step fails.
    """
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)
    path = Path(path)
    try:
        if path.suffix == ".ssp":
            execution = (CosimExecution.from_ssp_file(str(path), to_ns(step))
                         if pass_step_size else CosimExecution.from_ssp_file(str(path)))
        else:
            execution = CosimExecution.from_osp_config_file(str(path))
    except AssertionError as exc:
        raise LibcosimError(f"{path}: libcosim could not load the system: {exc}") from None
    n_samples = int(round(stop / step)) + 2
    observer = CosimObserver.create_time_series(buffer_size=n_samples) if record else None
    last = CosimObserver.create_last_value() if record else None
    refs = []
    if record:
        execution.add_observer(observer)
        execution.add_observer(last)
        by_name = {s.name.decode(): s.index for s in execution.slave_infos()}
        for col in variables:
            inst, var = col.split(".", 1)
            if inst not in by_name:
                raise LibcosimError(f"{path}: libcosim has no simulator {inst!r}")
            index = by_name[inst]
            names = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
            if var not in names:
                raise LibcosimError(f"{path}: simulator {inst!r} has no variable {var!r}")
            observer.start_time_series(index, names[var], CosimVariableType.REAL)
            refs.append((col, index, names[var]))
    if scenario is not None:
        from libcosimpy.CosimManipulator import CosimManipulator

        manager = CosimManipulator.create_scenario_manager()
        if not (execution.add_manipulator(manager)
                and execution.load_scenario(manager, str(scenario))):
            from libcosimpy._internal import get_last_error_message

            raise LibcosimError(f"{scenario}: libcosim could not load the scenario: "
                                f"{get_last_error_message()}")
    t0 = time.perf_counter()
    ok = execution.simulate_until(to_ns(stop))
    wall = time.perf_counter() - t0
    if not ok:
        from libcosimpy._internal import get_last_error_message

        raise LibcosimError(f"{path}: simulate_until({stop} s) failed: "
                            f"{get_last_error_message()}")
    result = SampledRun(wall_time=wall)
    if record:
        end = execution.status().current_time
        for col, index, ref in refs:
            times, steps, values = observer.time_series_real_samples(index, ref, from_step=0,
                                                                     sample_count=n_samples)
            times, values = list(times), list(values)
            result.steps = max(result.steps, len(times))
            if not times or times[-1] < end:
                # the time series ends one step short of the end (it holds the values at the
                # start of each step): the values at the end are the last-value observer's
                times.append(end)
                values.append(last.last_real_values(index, [ref])[0])
            result.times[col] = [t / NS_PER_S for t in times]
            result.columns[col] = values
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m orchestrator.interop.libcosim_run SYSTEM --stop T [--step H]``: run, report."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m orchestrator.interop.libcosim_run",
                                description="Run an exported .ssp or OSP folder in libcosim.")
    p.add_argument("system", help="the .ssp file or the folder with OspSystemStructure.xml")
    p.add_argument("--stop", type=float, required=True, help="stop time [s]")
    p.add_argument("--step", type=float, default=0.01, help="base step [s] (default 0.01)")
    args = p.parse_args(argv)
    try:
        res = run_libcosim(Path(args.system), args.stop, args.step, REPORT_COLUMNS)
    except LibcosimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(report_line("libcosim", args.system, args.stop, res, "samples"))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
