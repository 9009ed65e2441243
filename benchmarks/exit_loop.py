"""Exit check: many fresh processes load the three FMUs, run briefly and exit; count bad exits.

``python -m benchmarks.exit_loop [--runs 200] [--jobs 2] [--stop 1.0] [--without-fix]
[--valgrind N]``

Each child process runs the paper's case for ``--stop`` simulated seconds through the three
FMUs (``benchmarks.run.time_master``: load, run, free), prints ``ok`` and exits normally. A
normal exit is status 0 with ``ok`` printed; anything else (a signal such as SIGABRT -6 from
glibc's "corrupted double-linked list", SIGSEGV -11, another status) is counted abnormal and
its last stderr line is shown.

The cause this checks for is pythonfmu 0.7's use-after-free at process exit (see
``fmus/python_host.py``, "Exit"); ``time_master`` registers the fix
(:func:`orchestrator.core.signals.reset_pythonfmu_at_exit`; the FMUs would register it too, once per
process), ``--without-fix`` unregisters it in the child, to compare. The corruption only
sometimes makes glibc abort, so ``--valgrind N`` also
runs N children under valgrind (memcheck, ``PYTHONMALLOC=malloc``) and counts those whose
report has an invalid access in ``finalizePythonInterpreter``: every process shows it without
the fix.
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures as cf
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

ROOT = Path(__file__).resolve().parent.parent

CHILD = """
import atexit, sys
sys.path.insert(0, {root!r})
from pathlib import Path
from benchmarks.run import _scenario, time_master
from orchestrator.core import signals
time_master(_scenario({{"stop": {stop!r}}}), Path({fmu_dir!r}))
if {without_fix!r}:
    atexit.unregister(signals.reset_pythonfmu_state)
print("ok", flush=True)
"""


def child_code(fmu_dir: Path, stop: float, without_fix: bool) -> str:
    """The Python source one child runs."""
    return CHILD.format(root=str(ROOT), stop=stop, fmu_dir=str(fmu_dir), without_fix=without_fix)


def run_child(code: str, valgrind_log: Optional[Path] = None) -> Tuple[int, str, str]:
    """(status, stdout, last stderr line) of one child process."""
    cmd = [sys.executable, "-c", code]
    env = dict(os.environ)
    if valgrind_log is not None:
        cmd = ["valgrind", "--error-limit=no", f"--log-file={valgrind_log}"] + cmd
        env["PYTHONMALLOC"] = "malloc"
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=1800)
    lines = proc.stderr.strip().splitlines()
    return proc.returncode, proc.stdout, lines[-1] if lines else ""


def exit_loop(fmu_dir: Path, runs: int, jobs: int, stop: float, without_fix: bool,
              valgrind: int = 0) -> Dict[str, object]:
    """Run the children; counts of normal and abnormal exits (and valgrind findings)."""
    code = child_code(fmu_dir, stop, without_fix)
    counts: collections.Counter = collections.Counter()
    abnormal: List[str] = []
    t0 = time.perf_counter()
    with cf.ThreadPoolExecutor(jobs) as pool:
        for i, (rc, out, err) in enumerate(pool.map(lambda _: run_child(code), range(runs))):
            ok = rc == 0 and out.strip().endswith("ok")
            counts["normal" if ok else f"status {rc}"] += 1
            if not ok:
                abnormal.append(f"run {i}: status {rc}: {err}")
    res: Dict[str, object] = {"runs": runs, "fix": not without_fix, "stop_s": stop,
                              "counts": dict(counts), "abnormal": abnormal,
                              "wall_s": time.perf_counter() - t0}
    if valgrind:
        if shutil.which("valgrind") is None:
            res["valgrind"] = "valgrind not installed"
            return res
        found = 0
        with tempfile.TemporaryDirectory() as tmp:
            logs = [Path(tmp) / f"vg{i}.txt" for i in range(valgrind)]
            with cf.ThreadPoolExecutor(jobs) as pool:
                list(pool.map(lambda log: run_child(code, log), logs))
            for log in logs:
                if any("Invalid" in r and "finalizePythonInterpreter" in r
                       for r in _reports(log.read_text(errors="replace"))):
                    found += 1
        res["valgrind"] = {"runs": valgrind,
                           "invalid_access_in_finalizePythonInterpreter": found}
    return res


def _reports(text: str) -> List[str]:
    """The individual error reports of a valgrind log (blank-line separated)."""
    reports, current = [], []
    for line in text.splitlines():
        body = line.split("== ", 1)[1] if "== " in line else ""
        if body.strip():
            current.append(body)
        elif current:
            reports.append("\n".join(current))
            current = []
    if current:
        reports.append("\n".join(current))
    return reports


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the exit loop and print the counts; status 1 if any exit was abnormal."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.exit_loop", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=200, help="child processes (default 200)")
    ap.add_argument("--jobs", type=int, default=2, help="children at a time (default 2)")
    ap.add_argument("--stop", type=float, default=1.0, help="simulated seconds per child")
    ap.add_argument("--without-fix", action="store_true",
                    help="unregister orchestrator.core.signals.reset_pythonfmu_state in the child")
    ap.add_argument("--valgrind", type=int, default=0, metavar="N",
                    help="also run N children under valgrind and count the invalid accesses")
    ap.add_argument("--fmu-dir", default=None, help="built FMUs (default: build/fmus, built "
                    "if stale)")
    args = ap.parse_args(argv)
    if args.fmu_dir:
        fmu_dir = Path(args.fmu_dir)
    else:
        from benchmarks.run import _fmu_dir
        fmu_dir = _fmu_dir()
    res = exit_loop(fmu_dir, args.runs, args.jobs, args.stop, args.without_fix, args.valgrind)
    print(f"{res['runs']} processes ({'with' if res['fix'] else 'without'} the exit fix, "
          f"{res['stop_s']} s simulated each, {res['wall_s']:.0f} s): {res['counts']}")
    for line in res["abnormal"]:
        print("  " + line)
    if "valgrind" in res:
        print(f"valgrind: {res['valgrind']}")
    return 0 if not res["abnormal"] else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
