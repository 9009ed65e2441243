"""A generated bad-input campaign through the command line (issue #31's acceptance).

``python -m benchmarks.bad_inputs --cases 1000 --out benchmarks/results/bad-inputs``

Each case is one ``auv-cosim`` command in its own process, on an input made bad in one way,
drawn from a seeded generator over four kinds:

* ``scenario``: the paper's case (2 s) with one value made bad (NaN, inf, 1e308, 5e-324,
  negative, zero, a string, a Boolean, a table, an array, 2^31, a 5,000-digit integer,
  arrays nested 20,000 deep, a control character) at a random key (the simulation, an
  instance's FMU, rate or parameter, a connection, an event, the verdict), or the file
  itself damaged: a line deleted or repeated, cut at a random byte, bytes that are not
  UTF-8, replaced by a folder, a FIFO, ``/dev/zero``, an empty file, a sparse 5 MiB file;
* ``study``: a one-case study of the paper's case (1 s) damaged the same ways (its axes,
  ``[set]``, controllers, seeds);
* ``state``: a real state file (paper, saved at 1 s) with one key removed, retyped or given
  a bad value (its checksum recomputed half the time, so only the content checks stand),
  cut short, or not JSON;
* ``set``: ``--set INSTANCE.PARAMETER=VALUE`` with a random (existing or not) name and a bad
  value.

A case **passes** when its process ends by itself within the timeout (:data:`TIMEOUT`: no
hang), not by a signal, prints no Python traceback, and, if it refused the input (exit
status 2), left no results folder. A case that accepts its input (a mutation that happens to
be valid) passes the same way. The results file (``bad-inputs.json`` and ``.md``) gives the
counts by kind and outcome and every failing case with its command and stderr.

The FMUs are built once into a temporary folder (or taken from ``--fmu-dir``). Measured on
the 2-core machine: about 1 s per case (the interpreter's start and imports), 2 at a time.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

ROOT = Path(__file__).resolve().parent.parent
TIMEOUT = 60.0  # s: a refused input is refused in about 1 s; an accepted 2 s run takes ~3 s
KINDS = ("scenario", "study", "state", "set")

BAD_VALUES = [
    "nan", "inf", "-inf", "1e308", "-1e308", "5e-324", "-1", "0", "-0.0", '"x"', '""',
    "true", "false", "[]", "{}", "[1, 2]", "2147483648", "-2147483649", "9" * 5000,
    "[" * 20000 + "]" * 20000, '"\\u0000"', '"a\\nb"', '"' + "y" * 200 + '"', "1e-320",
    "{ a = 1 }", "0x7fffffff", "1_000_000_000_000",
]
SET_VALUES = BAD_VALUES + ["4\n[simulation]\nstop=1e9", "4\tx", "x" * 20000, "1e400",
                           "[" * 3000 + "]" * 3000, "\x7f", "'unterminated"]


def _paper(stop: float) -> str:
    text = (ROOT / "scenarios" / "paper.toml").read_text()
    lines = []
    for line in text.splitlines():
        if line.strip().startswith("stop") and "=" in line:
            line = f"stop = {stop}"
        lines.append(line)
    return "\n".join(lines) + "\n"


def _keys(text: str) -> List[Tuple[int, str]]:
    """(line index, key) of every ``key = value`` line of a TOML text."""
    out = []
    for i, line in enumerate(text.splitlines()):
        s = line.strip()
        if "=" in s and not s.startswith(("#", "[")) and not s.startswith('"'):
            out.append((i, s.split("=", 1)[0].strip()))
    return out


def _mutate_toml(text: str, rng: random.Random, folder: Path, name: str) -> Tuple[Path, str]:
    """A TOML file made bad one way; returns its path and what was done."""
    path = folder / name
    lines = text.splitlines()
    how = rng.choice(["value"] * 6 + ["delete", "repeat", "cut", "bytes", "event", "special"])
    if how == "value":
        i, key = rng.choice(_keys(text))
        value = rng.choice(BAD_VALUES)
        lines[i] = f"{key} = {value}"
        path.write_text("\n".join(lines) + "\n")
        return path, f"{key} = {value[:40]}"
    if how == "delete":
        i = rng.randrange(len(lines))
        del lines[i]
        path.write_text("\n".join(lines) + "\n")
        return path, f"line {i + 1} deleted"
    if how == "repeat":
        i = rng.randrange(len(lines))
        lines.insert(i, lines[i])
        path.write_text("\n".join(lines) + "\n")
        return path, f"line {i + 1} repeated"
    if how == "cut":
        n = rng.randrange(len(text))
        path.write_text(text[:n])
        return path, f"cut at byte {n}"
    if how == "bytes":
        n = rng.randrange(len(text))
        data = text.encode()
        path.write_bytes(data[:n] + bytes(rng.randrange(128, 256) for _ in range(4)) + data[n:])
        return path, f"non-UTF-8 bytes at {n}"
    if how == "event":
        value = rng.choice(BAD_VALUES[:14])
        key = rng.choice(["time", "value", "duration"])
        fields = {"time": "1.0", "value": "0.0", "duration": "0.5"}
        fields[key] = value
        var = rng.choice(["plant.tau_q", "plant.X_u", "plant.nope", "ghost.tau_q", "target.U_d",
                          "controller.mode", "plant.xi"])
        action = rng.choice(["override", "bias", "hold", "reset", "explode"])
        body = "".join(f"{k} = {v}\n" for k, v in fields.items()
                       if not (action in ("reset", "hold") and k == "value"))
        path.write_text(text + f'\n[[events]]\nvariable = "{var}"\naction = "{action}"\n{body}')
        return path, f"event {action} {var} {key} = {value[:40]}"
    special = rng.choice(["folder", "fifo", "dev_zero", "empty", "sparse"])
    if special == "folder":
        path.mkdir()
    elif special == "fifo":
        os.mkfifo(path)
    elif special == "dev_zero":
        path.symlink_to("/dev/zero")
    elif special == "empty":
        path.write_text("")
    else:
        with open(path, "wb") as fh:
            fh.truncate(5 * 1024 ** 2)
    return path, f"the file is {special}"


def _study_text(scenario: Path) -> str:
    return (f'name = "campaign"\nscenarios = ["{scenario}"]\n\n[set]\n'
            '"simulation.stop" = 1.0\n\n[controllers.antsmc]\nfmu = "AntsmcController"\n'
            "parameters = { mode = 0 }\n\n[seeds]\n"
            'key = "instances.target.parameters.seed"\nvalues = [1]\n')


def _mutate_state(data: Dict[str, Any], rng: random.Random, folder: Path
                  ) -> Tuple[Path, str]:
    path = folder / "state.json"
    how = rng.choice(["value"] * 5 + ["delete", "cut", "text"])
    if how in ("cut", "text"):
        raw = json.dumps(data).encode()
        if how == "cut":
            n = rng.randrange(len(raw))
            path.write_bytes(raw[:n])
            return path, f"cut at byte {n}"
        path.write_text("not json {")
        return path, "not JSON"
    body = json.loads(json.dumps(data))
    # a random key path into the tree (dicts and lists), the FMU blobs' text included
    node: Any = body
    trail: List[Any] = []
    while isinstance(node, (dict, list)) and node and (not trail or rng.random() < 0.75):
        key = rng.choice(list(node)) if isinstance(node, dict) else rng.randrange(len(node))
        trail.append(key)
        parent, node = node, node[key]
    if not trail:
        return _mutate_state(data, rng, folder)
    what = ".".join(str(k) for k in trail)
    if how == "delete":
        del parent[trail[-1]]
        what = f"{what} deleted"
    else:
        value = rng.choice([None, True, "x", "100", 100.5, 2 ** 70, -1, float("nan"),
                            float("inf"), [], {}, [1, 2, 3], 1e308, 0])
        if isinstance(node, str) and len(node) > 64 and rng.random() < 0.5:
            raw = bytearray(base64.b64decode(node + "=" * (-len(node) % 4)))
            if raw:
                raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
            value = base64.b64encode(bytes(raw)).decode()
            what = f"{what}: one bit flipped in the blob"
        else:
            what = f"{what} = {value!r}"
        parent[trail[-1]] = value
    if rng.random() < 0.5:  # crafted: the checksum recomputed (only the content checks stand)
        from orchestrator.core.state import canonical

        plain = {k: v for k, v in body.items() if k != "sha256"}
        try:
            body["sha256"] = hashlib.sha256(canonical(plain)).hexdigest()
            what += " (checksum recomputed)"
        except (TypeError, ValueError):
            pass
    path.write_text(json.dumps(body))
    return path, what


class Campaign:
    """The generated cases and their outcomes (see the module notes)."""

    def __init__(self, out: Path, fmu_dir: Path, seed: int) -> None:
        self.out, self.fmu_dir, self.seed = out, fmu_dir, seed
        self.work = Path(tempfile.mkdtemp(prefix="bad-inputs-", dir=out))
        self.base_state: Optional[Dict[str, Any]] = None

    def _cli(self, *args: str) -> List[str]:
        return [sys.executable, "-m", "orchestrator.cli", *args]

    def prepare(self) -> None:
        """A real state file (paper, saved at 1 s) to mutate."""
        state = self.work / "base-state.json"
        proc = subprocess.run(self._cli("run", "paper", "--stop", "2", "--fmu-dir",
                                        str(self.fmu_dir), "--no-build", "-q", "--no-figures",
                                        "--out", str(self.work / "base-run"), "--save-state",
                                        "1", str(state)),
                              cwd=ROOT, capture_output=True, text=True, timeout=120)
        if proc.returncode not in (0, 3):
            raise RuntimeError(f"the base run failed: {proc.stderr}")
        self.base_state = json.loads(state.read_text())

    def make(self, i: int) -> Tuple[str, str, List[str], Path]:
        """Case ``i``: its kind, what was done, its command and its --out folder."""
        rng = random.Random(f"{self.seed}-{i}")
        kind = KINDS[i % len(KINDS)]
        folder = self.work / f"case-{i:04d}"
        folder.mkdir()
        out = folder / "out"
        common = ["--fmu-dir", str(self.fmu_dir), "--no-build", "-q"]
        if kind == "scenario":
            path, what = _mutate_toml(_paper(2.0), rng, folder, "scenario.toml")
            cmd = self._cli("run", str(path), *common, "--no-figures", "--out", str(out))
        elif kind == "study":
            scenario = folder / "paper.toml"
            scenario.write_text(_paper(1.0))
            path, what = _mutate_toml(_study_text(scenario), rng, folder, "study.toml")
            cmd = self._cli("study", str(path), *common, "--workers", "1", "--out", str(out))
        elif kind == "state":
            assert self.base_state is not None
            path, what = _mutate_state(self.base_state, rng, folder)
            cmd = self._cli("run", "paper", "--stop", "2", *common, "--no-figures",
                            "--from-state", str(path), "--out", str(out))
        else:
            inst = rng.choice(["controller", "plant", "target", "ghost", ""])
            param = rng.choice(["delta_0", "k_delta", "X_u", "tau_u_max", "seed", "mode",
                                "nope", "U_d", ""])
            value = rng.choice(SET_VALUES)
            what = f"--set {inst}.{param}={value[:40]!r}"
            cmd = self._cli("run", "paper", "--stop", "2", *common, "--no-figures", "--set",
                            f"{inst}.{param}={value}", "--out", str(out))
        return kind, what, cmd, out

    def run_one(self, i: int) -> Dict[str, Any]:
        """Run case ``i`` in its own process; its outcome and problems (module notes)."""
        kind, what, cmd, out = self.make(i)
        t0 = time.monotonic()
        try:
            proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True,
                                  timeout=TIMEOUT, errors="replace")
            rc, err = proc.returncode, proc.stderr
        except subprocess.TimeoutExpired as exc:
            rc, err = None, (exc.stderr or b"").decode(errors="replace") if isinstance(
                exc.stderr, bytes) else (exc.stderr or "")
        problems = []
        if rc is None:
            problems.append("hang")
        elif rc < 0:
            problems.append(f"signal {-rc}")
        if "Traceback (most recent call last)" in err:
            problems.append("traceback")
        if rc == 2 and out.exists():
            problems.append("folder created for a refused input")
        outcome = ("refused" if rc == 2 else "accepted" if rc in (0, 1, 3) else
                   "interrupted" if rc == 130 else f"status {rc}")
        result = {"case": i, "kind": kind, "what": what, "rc": rc, "outcome": outcome,
                  "seconds": round(time.monotonic() - t0, 2), "problems": problems,
                  "stderr_lines": err.count("\n")}
        if problems:
            result["command"] = [c[:200] for c in cmd]
            result["stderr"] = err[-2000:]
        shutil.rmtree(self.work / f"case-{i:04d}", ignore_errors=True)
        return result


def run_campaign(n: int, out: Path, fmu_dir: Optional[Path] = None, seed: int = 31,
                 workers: int = 2) -> Dict[str, Any]:
    """Run ``n`` cases; return the summary (counts, failing cases)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    built = None
    if fmu_dir is None:  # built for the campaign, removed after it
        from fmus.build import build_all

        built = fmu_dir = Path(tempfile.mkdtemp(prefix="bad-inputs-fmus-"))
        build_all(fmu_dir)
    campaign = Campaign(out, Path(fmu_dir), seed)
    try:
        campaign.prepare()
        t0 = time.monotonic()
        with ThreadPoolExecutor(workers) as pool:
            results = list(pool.map(campaign.run_one, range(n)))
        wall = time.monotonic() - t0
    finally:
        shutil.rmtree(campaign.work, ignore_errors=True)
        if built is not None:
            shutil.rmtree(built, ignore_errors=True)
    counts: Dict[str, Dict[str, int]] = {}
    for r in results:
        by = counts.setdefault(r["kind"], {})
        by[r["outcome"]] = by.get(r["outcome"], 0) + 1
    failing = [r for r in results if r["problems"]]
    return {"cases": n, "seed": seed, "wall_time": round(wall, 1), "counts": counts,
            "tracebacks": sum("traceback" in r["problems"] for r in results),
            "signals": sum(any(p.startswith("signal") for p in r["problems"]) for r in results),
            "hangs": sum("hang" in r["problems"] for r in results),
            "folders_for_refused": sum("folder created for a refused input" in r["problems"]
                                       for r in results),
            "failing": failing,
            "slowest": sorted(results, key=lambda r: -r["seconds"])[:5]}


def _markdown(summary: Dict[str, Any]) -> str:
    lines = [f"# Bad-input campaign: {summary['cases']} cases (seed {summary['seed']})", "",
             "`python -m benchmarks.bad_inputs --cases "
             f"{summary['cases']} --out benchmarks/results/bad-inputs` "
             f"({summary['wall_time']} s on 2 workers)", "",
             f"- tracebacks: {summary['tracebacks']}", f"- signals: {summary['signals']}",
             f"- hangs over {TIMEOUT:g} s: {summary['hangs']}",
             f"- a results folder for a refused input: {summary['folders_for_refused']}", "",
             "| kind | " + " | ".join(("refused", "accepted", "other")) + " |", "|---|---|---|---|"]
    for kind, by in summary["counts"].items():
        other = sum(v for k, v in by.items() if k not in ("refused", "accepted"))
        lines.append(f"| {kind} | {by.get('refused', 0)} | {by.get('accepted', 0)} | {other} |")
    if summary["failing"]:
        lines += ["", "## Failing cases", ""]
        for r in summary["failing"]:
            lines.append(f"- case {r['case']} ({r['kind']}: {r['what']}): "
                         f"{', '.join(r['problems'])}")
    return "\n".join(lines) + "\n"


def main(argv: Optional[List[str]] = None) -> int:
    """Command line: ``--cases N --out DIR [--fmu-dir DIR] [--seed S]``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=1000)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "bad-inputs")
    p.add_argument("--fmu-dir", type=Path)
    p.add_argument("--seed", type=int, default=31)
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    summary = run_campaign(args.cases, args.out, args.fmu_dir, args.seed, args.workers)
    (args.out / "bad-inputs.json").write_text(json.dumps(summary, indent=2) + "\n")
    (args.out / "bad-inputs.md").write_text(_markdown(summary))
    print(_markdown(summary))
    return 0 if not summary["failing"] else 1


if __name__ == "__main__":
    sys.exit(main())
