"""``auv-cosim tune``: the parameters of a controller FMU tuned on a study's scenarios (#22).

A **tune file** names a study (its scenarios, ``[set]``, grid, Monte Carlo samples and seeds
are the training cases), the controller to tune (a ``[controllers.<label>]`` of that study, or
its own ``[controller]`` table with ``fmu = "path/to/any.fmu"``), the search space, the
objective and the search::

    name = "pid-train"
    study = "../studies/benchmark-train.toml"
    controller = "pid"
    [parameters]
    Kp_u = { low = 1.0, high = 10.0, log = true }
    Kp_q = { low = 1.0, high = 10.0, log = true }
    Kp_r = { same_as = "Kp_q" }  # not searched: the value of Kp_q
    N_d = { low = 2, high = 20, int = true }
    anti_windup = { choices = [true, false] }
    [objective]                  # optional: default the benchmark's score (score.BENCHMARK)
    penalty = 100.0
    [search]
    sampler = "tpe"              # or "cmaes"
    trials = 40
    seed = 1
    start = true                 # trial 0: the controller's own values, where they are one

Each **trial** is a study of the training cases with the controller's parameters set to the
trial's values, run by :func:`~orchestrator.study.run.run_study` into ``DIR/trials/<n>/`` on the
local pool or Dask: its cases run in parallel, its value is the mean score over them
(:func:`~orchestrator.study.score.case_score`). Trials run one after the other, so the sequence
of trials depends only on the tune file and the seed, never on the number of workers or the
back-end; the sampler of trial n is seeded with SHA-256 of ``"<seed>/<n>"`` (TPE or CMA-ES,
Optuna), and it sees the finished trials 0..n-1 only.

**Resuming.** The trials are kept in Optuna's journal storage, ``DIR/optuna.journal``. Ctrl-C
(or SIGTERM) stops between two cases; the trial in flight stays ``RUNNING`` in the journal with
its finished cases in its folder. Rerunning the same command evaluates that trial again (its
finished cases are kept, like a study's) and goes on, so an interrupted and resumed tune gives
the trials of an uninterrupted one. A tune file whose search changed (parameters, ranges,
objective, sampler, seed, the study's cases) is refused in the same folder; a larger
``trials`` goes on.

**Outputs** in ``DIR``: ``trials.csv`` (a row per trial: number, state, value, cases, cases
tracked or recovered, the parameters), ``best.toml`` (the best trial's ``[controllers.<label>]``
table, which a study file takes as it is), ``convergence.png`` (each trial's value, the best so
far and the untuned controller's value), ``defaults/`` (the untuned controller on the same
cases, the reference of the figure and of best.toml's header) and ``tune.json``.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import json
import logging
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

from orchestrator.core.errors import AuvCosimError
from orchestrator.core.output import OutputDirError, write_text_atomic
from orchestrator.core.reading import json_or_none
from orchestrator.study.columns import read_rows
from orchestrator.study.locate import Located
from orchestrator.study.model import CONTROLLER, Controller, Study
from orchestrator.study.score import Objective, ObjectiveError, case_score, objective_from_table
from orchestrator.study.spec import StudyError, load_study

__all__ = ["Param", "TuneError", "TuneFolderError", "TuneResult", "TuneSpec", "load_tune",
           "run_tune", "toml_table"]

log = logging.getLogger("auv_cosim.tune")

TOP = {"name", "description", "study", "controller", "label", "parameters", "objective",
       "search"}
SEARCH_KEYS = {"sampler", "trials", "seed", "start", "startup_trials"}
SAMPLERS = ("tpe", "cmaes")
JOURNAL = "optuna.journal"
FINISHED = ("COMPLETE", "FAIL")  # Optuna's states of a trial that has its outcome
OPTUNA_STUDY = "tune"


class TuneError(StudyError):
    """A tune file that does not declare a usable tuning (names the file, line and key)."""


class TuneFolderError(OutputDirError):
    """The output folder holds another tune, or this tune with another search (names it)."""


class TuneInfrastructureError(AuvCosimError, RuntimeError):
    """A trial's cases failed for infrastructure reasons: its value is unknown; rerun."""


@dataclass(frozen=True)
class Param:
    """One parameter of the search space (a float or int range, or a list of choices)."""

    name: str
    low: Optional[float] = None
    high: Optional[float] = None
    log: bool = False
    integer: bool = False
    step: Optional[float] = None
    choices: Optional[Tuple[Any, ...]] = None
    same_as: Optional[str] = None  # not searched: takes that parameter's value

    def distribution(self) -> Any:
        """The Optuna distribution."""
        from optuna.distributions import (
            CategoricalDistribution,
            FloatDistribution,
            IntDistribution,
        )

        if self.choices is not None:
            return CategoricalDistribution(list(self.choices))
        if self.integer:
            return IntDistribution(int(self.low), int(self.high), log=self.log,
                                   step=int(self.step or 1))
        return FloatDistribution(float(self.low), float(self.high), log=self.log,
                                 step=self.step)

    def contains(self, value: Any) -> bool:
        """Whether ``value`` is in the search space (a start point must be)."""
        if self.choices is not None:
            return value in self.choices
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if self.integer and not float(value).is_integer():
            return False
        return self.low <= value <= self.high

    def text(self) -> str:
        """``[1, 10] log``, ``{0, 1}`` or ``= Kp_q``."""
        if self.same_as is not None:
            return f"= {self.same_as}"
        if self.choices is not None:
            return "{" + ", ".join(map(str, self.choices)) + "}"
        kind = " int" if self.integer else ""
        return f"[{self.low:g}, {self.high:g}]{' log' if self.log else ''}{kind}"


@dataclass
class TuneSpec:
    """A checked tune file (see the module notes)."""

    name: str
    path: Optional[Path]
    text: str
    study: Study
    controller: Controller
    label: str
    params: List[Param]
    objective: Objective
    sampler: str = "tpe"
    trials: int = 20
    seed: int = 0
    start: bool = True
    startup_trials: int = 5
    description: str = ""

    @property
    def searched(self) -> List[Param]:
        """The parameters of the search space (not those tied by ``same_as``)."""
        return [p for p in self.params if p.same_as is None]

    def full(self, values: Mapping[str, Any]) -> Dict[str, Any]:
        """A trial's values with the tied parameters (``same_as``) filled in."""
        out = dict(values)
        for p in self.params:
            if p.same_as is not None and p.same_as in out:
                out[p.name] = out[p.same_as]
        return out

    def digest(self) -> str:
        """What a resumed tune must share with the first run (not the trial budget)."""
        d = {"study": self.study.text,  # its text, not its path: a moved checkout resumes
             "controller": [self.controller.fmu, self.controller.parameters,
                            self.controller.inherit, list(self.controller.carry)],
             "params": [p.__dict__ for p in self.params],
             "objective": [self.objective.terms, self.objective.penalty, self.objective.ok],
             "sampler": self.sampler, "seed": self.seed, "start": self.start,
             "startup_trials": self.startup_trials}
        text = json.dumps(d, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# -- the tune file -----------------------------------------------------------------------------
def _param(name: str, spec: Any, where: str) -> Param:
    if not isinstance(spec, Mapping):
        raise TuneError(f"{where}: parameters.{name} must be a table {{ low = ..., high = ... }} "
                        "or {{ choices = [...] }}")
    bad = sorted(set(spec) - {"low", "high", "log", "int", "step", "choices", "same_as"})
    if bad:
        raise TuneError(f"{where}: parameters.{name}: unknown key {bad[0]!r} (known: low, high, "
                        "log, int, step, choices, same_as)")
    if "same_as" in spec:
        other = spec["same_as"]
        if set(spec) - {"same_as"} or not isinstance(other, str):
            raise TuneError(f"{where}: parameters.{name}: same_as = \"<another parameter>\" "
                            "stands alone")
        return Param(name, same_as=other)
    if "choices" in spec:
        choices = spec["choices"]
        if set(spec) - {"choices"} or not isinstance(choices, list) or not choices:
            raise TuneError(f"{where}: parameters.{name}: choices = [...] (a non-empty list) "
                            "stands alone")
        return Param(name, choices=tuple(choices))
    low, high = spec.get("low"), spec.get("high")
    for key, v in (("low", low), ("high", high)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise TuneError(f"{where}: parameters.{name}: {key} = {v!r} must be a finite number")
    if not low < high:
        raise TuneError(f"{where}: parameters.{name}: low = {low!r} must be below high = "
                        f"{high!r}")
    log_ = spec.get("log", False)
    integer = spec.get("int", False)
    if not isinstance(log_, bool) or not isinstance(integer, bool):
        raise TuneError(f"{where}: parameters.{name}: log and int are true or false")
    if log_ and low <= 0:
        raise TuneError(f"{where}: parameters.{name}: log = true needs low > 0, not {low!r}")
    step = spec.get("step")
    if step is not None and (isinstance(step, bool) or not isinstance(step, (int, float))
                             or step <= 0 or log_):
        raise TuneError(f"{where}: parameters.{name}: step = {step!r} must be a positive number "
                        "(and goes without log)")
    if integer and not (float(low).is_integer() and float(high).is_integer()):
        raise TuneError(f"{where}: parameters.{name}: int = true needs whole low and high")
    return Param(name, float(low), float(high), log_, integer,
                 float(step) if step is not None else None)


def load_tune(path: Any) -> TuneSpec:
    """Read and check a tune file (module notes) and the study it names.

    Raises
    ------
    TuneError
        Naming the file, line and key at fault; the study's own errors as
        :class:`~orchestrator.study.spec.StudyError`.
    """
    from orchestrator.core.scenario import read_toml
    from orchestrator.study.spec import _controllers

    path = Path(path)
    data, text = read_toml(path, "tune", TuneError)
    loc = Located(path, text)
    extra = sorted(set(data) - TOP)
    if extra:
        import difflib

        close = difflib.get_close_matches(extra[0], sorted(TOP), n=1)
        raise TuneError(f"{loc.at(extra[0])}: unknown key {extra[0]!r} at the top of the tune "
                        f"file{f' (did you mean {close[0]!r}?)' if close else ''}; known: "
                        f"{', '.join(sorted(TOP))}")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
        raise TuneError(f"{loc.at('name')}: name = {name!r} must be a plain file name")
    raw_study = data.get("study")
    if not isinstance(raw_study, str):
        raise TuneError(f"{loc.at()}: a tune file needs study = \"<study file>\" (its "
                        "scenarios and seeds are the training cases)")
    study_path = Path(raw_study)
    if not study_path.is_absolute() and (path.parent / study_path).is_file():
        study_path = path.parent / study_path
    study = load_study(study_path)
    raw_ctrl = data.get("controller")
    if isinstance(raw_ctrl, str):
        if raw_ctrl not in study.controllers:
            known = ", ".join(study.controllers) or "none"
            raise TuneError(f"{loc.at('controller')}: controller = {raw_ctrl!r} is not a "
                            f"[controllers.<label>] of {study.path} (it has: {known}); or give "
                            "a [controller] table with fmu = \"...\"")
        ctrl = study.controllers[raw_ctrl]
        base_label = raw_ctrl
    elif isinstance(raw_ctrl, Mapping):
        ctrl = _controllers({"tuned": raw_ctrl}, loc)["tuned"]
        ctrl.where = loc.at("controller")
        base_label = Path(ctrl.fmu).stem
    else:
        raise TuneError(f"{loc.at()}: a tune file needs controller = \"<label of the study>\" "
                        "or a [controller] table (fmu, inherit, carry, parameters)")
    label = data.get("label", f"{base_label}-tuned")
    if not isinstance(label, str) or not label:
        raise TuneError(f"{loc.at('label')}: label = {label!r} must be a plain name")
    raw_params = data.get("parameters")
    if not isinstance(raw_params, Mapping) or not raw_params:
        raise TuneError(f"{loc.at('parameters')}: [parameters] must hold at least one "
                        "parameter = { low = ..., high = ... } to tune")
    params = [_param(k, v, loc.at("parameters", k)) for k, v in raw_params.items()]
    searched = {p.name for p in params if p.same_as is None}
    for p in params:
        if p.same_as is not None and p.same_as not in searched:
            raise TuneError(f"{loc.at('parameters', p.name)}: parameters.{p.name}: same_as = "
                            f"{p.same_as!r} is not a searched parameter of [parameters] "
                            f"({', '.join(sorted(searched))})")
    try:
        objective = objective_from_table(data.get("objective"), loc.at("objective"))
    except ObjectiveError as exc:
        raise TuneError(str(exc)) from None
    search = data.get("search", {})
    if not isinstance(search, Mapping):
        raise TuneError(f"{loc.at('search')}: [search] must be a table")
    bad = sorted(set(search) - SEARCH_KEYS)
    if bad:
        raise TuneError(f"{loc.at('search', bad[0])}: unknown key {bad[0]!r} in [search] "
                        f"(known: {', '.join(sorted(SEARCH_KEYS))})")
    spec = TuneSpec(name, path, text, study, ctrl, label, params, objective,
                    description=str(data.get("description", "")))
    _apply_search(spec, search, loc)
    return spec


def _apply_search(spec: TuneSpec, search: Mapping[str, Any], loc: Located) -> None:
    sampler = search.get("sampler", spec.sampler)
    if sampler not in SAMPLERS:
        raise TuneError(f"{loc.at('search', 'sampler')}: sampler = {sampler!r} must be one of "
                        f"{', '.join(SAMPLERS)}")
    spec.sampler = sampler
    for key in ("trials", "seed", "startup_trials"):
        v = search.get(key, getattr(spec, key))
        low = 1 if key == "trials" else 0
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise TuneError(f"{loc.at('search', key)}: {key} = {v!r} must be an integer >= "
                            f"{low}")
        setattr(spec, key, v)
    start = search.get("start", spec.start)
    if not isinstance(start, bool):
        raise TuneError(f"{loc.at('search', 'start')}: start = {start!r} must be true or false")
    spec.start = start


# -- one trial: a study of the training cases ----------------------------------------------------
def trial_study(spec: TuneSpec, values: Mapping[str, Any], name: str, label: str) -> Study:
    """One trial's study: the tune's study with only the tuned controller, set to ``values``."""
    s = copy.copy(spec.study)
    c = spec.controller
    s.controllers = {label: Controller(label, c.fmu, {**c.parameters, **dict(values)},
                                       c.inherit, c.carry, c.where)}
    s.name = name
    s.reference = None
    s.description = f"{spec.name}: {label}"
    return s


def _sampler_seed(seed: int, n: int) -> int:
    return int(hashlib.sha256(f"{seed}/{n}".encode()).hexdigest()[:8], 16)


def _sampler(spec: TuneSpec, n: int) -> Any:
    import optuna

    s = _sampler_seed(spec.seed, n)
    if spec.sampler == "cmaes":
        return optuna.samplers.CmaEsSampler(
            seed=s, n_startup_trials=spec.startup_trials, warn_independent_sampling=False,
            independent_sampler=optuna.samplers.RandomSampler(seed=s))
    return optuna.samplers.TPESampler(seed=s, n_startup_trials=spec.startup_trials)


@dataclass
class Evaluation:
    """What one trial (or the untuned controller) gave on the training cases."""

    value: Optional[float]
    cases: int
    ok: int
    interrupted: bool = False
    error: str = ""


@dataclass
class TuneResult:
    """What :func:`run_tune` did.

    Attributes
    ----------
    out : Path
        The tune's folder.
    trials : list of dict
        Every trial: number, state, value, params, cases, ok.
    best : dict or None
        The best finished trial (number, value, params).
    defaults : float or None
        The untuned controller's value on the same cases.
    interrupted : bool
        Stopped by a signal; rerun the same command to go on.
    ran : int
        Trials evaluated by this run (a resumed one included).
    """

    out: Path
    trials: List[Dict[str, Any]] = field(default_factory=list)
    best: Optional[Dict[str, Any]] = None
    defaults: Optional[float] = None
    interrupted: bool = False
    ran: int = 0
    files: List[Path] = field(default_factory=list)


def _evaluate(spec: TuneSpec, values: Mapping[str, Any], folder: Path, name: str, label: str,
              fmu_dir: Path, backend: Any) -> Evaluation:
    """Run the training cases with ``values`` into ``folder``; their mean score."""
    from orchestrator.study.cases import prepare
    from orchestrator.study.run import run_study

    study = trial_study(spec, spec.full(values), name, label)
    try:
        cases = prepare(study, fmu_dir)
    except StudyError as exc:  # e.g. values that the FMU's own checks refuse together
        return Evaluation(None, 0, 0, error=str(exc))
    run = run_study(study, cases, folder, fmu_dir, backend, progress=False, report=False,
                    traces=False)
    if run.interrupted:
        return Evaluation(None, len(cases), 0, interrupted=True)
    if run.infrastructure:
        first = run.infrastructure[0]
        raise TuneInfrastructureError(
            f"{folder}: {len(run.infrastructure)} case(s) failed for infrastructure reasons "
            f"(first: case {first['id']}: {first.get('error')}); the trial's value is unknown: "
            "rerun the same command to run them again")
    ids = {c.id for c in cases}
    rows = [r for r in read_rows(folder / "kpis.csv") if r.get("case") in ids]
    scores = [x for x in (case_score(r, spec.objective) for r in rows) if x is not None]
    ok = sum(1 for r in rows if r.get("verdict") in spec.objective.ok)
    value = sum(scores) / len(scores) if scores and len(scores) == len(ids) else None
    return Evaluation(value, len(rows), ok,
                      error="" if value is not None else "cases without a score")


def _start_point(spec: TuneSpec, fmu_dir: Path) -> Dict[str, Any]:
    """The start point: the untuned controller's values of the tuned parameters.

    Only where one value holds in every case (the table's value, else the scenario's, else the
    FMU's default) and lies in the search space.
    """
    from orchestrator.core.fmi import read_fmu
    from orchestrator.study.cases import prepare

    study = trial_study(spec, {}, f"{spec.name}-defaults", "defaults")
    cases = prepare(study, fmu_dir)
    starts: Dict[str, Any] = {}
    models: Dict[str, Any] = {}
    for p in spec.searched:
        seen = set()
        for c in cases:
            params = c.scenario.instances[CONTROLLER].parameters
            if p.name in params:
                seen.add(json.dumps(params[p.name]))
                continue
            path = str(c.fmus[CONTROLLER])
            if path not in models:
                models[path] = {v.name: v for v in read_fmu(Path(path)).modelVariables}
            var = models[path].get(p.name)
            if var is None:
                raise TuneError(f"{spec.path}: parameters.{p.name}: the controller FMU "
                                f"{Path(path).name} has no parameter {p.name!r}")
            seen.add(json.dumps(_typed(var.start, var.type)))
        if len(seen) == 1:
            value = json.loads(next(iter(seen)))
            if p.contains(value):
                starts[p.name] = value
    return starts


def _typed(text: Any, type_: str) -> Any:
    if text is None:
        return None
    if type_ == "Real":
        return float(text)
    if type_ == "Integer":
        return int(text)
    if type_ == "Boolean":
        return str(text).lower() in ("true", "1")
    return text


# -- files --------------------------------------------------------------------------------------
def toml_value(v: Any) -> str:
    """A TOML literal of a scalar (or a list of scalars)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return json.dumps(str(v))


def toml_table(label: str, controller: Controller, values: Mapping[str, Any],
               comment: str = "") -> str:
    """A ``[controllers.<label>]`` table for a study file (checked by parsing it back)."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib

    lines = [f"# {line}" for line in comment.splitlines()]
    bare = label.replace("-", "").replace("_", "").isalnum() and label.isascii()
    lines.append(f"[controllers.{label if bare else json.dumps(label)}]")
    lines.append(f"fmu = {toml_value(controller.fmu)}")
    if controller.inherit is not None:
        lines.append(f"inherit = {toml_value(controller.inherit)}")
    if controller.carry:
        lines.append(f"carry = {toml_value(list(controller.carry))}")
    params = {**controller.parameters, **dict(values)}
    lines.append("parameters = { " + ", ".join(f"{k} = {toml_value(v)}"
                                               for k, v in params.items()) + " }")
    text = "\n".join(lines) + "\n"
    back = tomllib.loads(text)["controllers"][label]["parameters"]
    assert back == params, (back, params)  # the table says exactly the values (a bug if not)
    return text


def _trials_csv(path: Path, trials: List[Dict[str, Any]], params: List[Param]) -> None:
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["trial", "state", "value", "cases", "ok", *[p.name for p in params]])
    for t in trials:
        w.writerow([t["number"], t["state"], "" if t["value"] is None else repr(t["value"]),
                    t.get("cases", ""), t.get("ok", ""),
                    *[toml_value(t["params"].get(p.name)) if p.name in t["params"] else ""
                      for p in params]])
    write_text_atomic(path, buf.getvalue())


def _convergence(path: Path, trials: List[Dict[str, Any]], defaults: Optional[float],
                 title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from orchestrator.auv.plots import save_png

    done = [t for t in trials if t["value"] is not None]
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    if done:
        xs = [t["number"] for t in done]
        ys = [t["value"] for t in done]
        ax.plot(xs, ys, "o", ms=4, color="C0", label="trial")
        best, bx, by = math.inf, [], []
        for x, y in zip(xs, ys):
            best = min(best, y)
            bx.append(x)
            by.append(best)
        ax.step(bx, by, where="post", color="C1", lw=1.5, label="best so far")
        values = ys + ([defaults] if defaults is not None else [])
        if min(values) > 0 and max(values) / min(values) > 30.0:
            ax.set_yscale("log")
    failed = [t["number"] for t in trials if t["state"] == "FAIL"]
    if failed:
        ax.plot(failed, [1.0] * len(failed), "x", color="#d62728", ms=7,
                transform=ax.get_xaxis_transform(), clip_on=False,
                label=f"failed trial ({len(failed)})")
    if defaults is not None:
        ax.axhline(defaults, color="0.3", ls="--", lw=1.0, label="untuned controller")
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("trial")
    ax.set_ylabel("objective: mean score over the training cases (lower is better)")
    ax.yaxis.label.set_fontsize(8)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_png(fig, path)


# -- the tuning -------------------------------------------------------------------------------
def _check_folder(out: Path, spec: TuneSpec) -> None:
    """Refuse a folder of another tune, or of this tune with another search."""
    other = json_or_none(out / "tune.json")
    if not isinstance(other, dict):
        if (out / JOURNAL).exists():
            raise TuneFolderError(f"{out}: holds {JOURNAL} without a readable tune.json; "
                                  "choose another --out (or move that folder away)")
        if (out / "kpis.csv").exists():
            raise TuneFolderError(f"{out}: holds a study's kpis.csv; choose another --out for "
                                  "the tune")
        return
    if other.get("name") != spec.name:
        raise TuneFolderError(f"{out}: holds the tune {other.get('name')!r}; the tune "
                              f"{spec.name!r} would mix its trials in: choose another --out")
    if other.get("digest") != spec.digest():
        raise TuneFolderError(f"{out}: holds the trials of {spec.name!r} with another search "
                              "(parameters, ranges, objective, sampler, seed or cases changed); "
                              "choose another --out, or move that folder away to start again")


def _frozen(t: Any) -> Dict[str, Any]:
    return {"number": t.number, "state": t.state.name, "value": t.value,
            "params": dict(t.params), "cases": t.user_attrs.get("cases"),
            "ok": t.user_attrs.get("ok"), "error": t.user_attrs.get("error", "")}


def run_tune(spec: TuneSpec, out: Path, fmu_dir: Path, backend: Any = None,
             on_trial: Optional[Callable[[Dict[str, Any]], None]] = None) -> TuneResult:
    """Tune ``spec`` into ``out`` (see the module notes); resumes what ``out`` holds.

    Parameters
    ----------
    spec : TuneSpec
        From :func:`load_tune` (``spec.trials``, ``seed``, ``sampler`` may be changed first).
    out : Path
        The tune's folder (created).
    fmu_dir : Path
        The built FMUs.
    backend : Backend, optional
        :class:`~orchestrator.study.execute.LocalBackend` (default) or a connected
        :class:`~orchestrator.study.execute.DaskBackend`; each trial's cases run on it.
    on_trial : callable, optional
        Called with each finished trial (a dict as in :attr:`TuneResult.trials`).

    Raises
    ------
    OutputLockedError
        Another writer holds ``out``.
    TuneFolderError
        ``out`` holds another tune or this tune with another search.
    TuneInfrastructureError
        A trial's cases failed for infrastructure reasons (rerun to go on).
    OutputWriteError
        A file could not be written (names it).
    """
    import optuna

    from orchestrator.core.lock import output_lock
    from orchestrator.core.signals import deferred_interrupts
    from orchestrator.study.execute import LocalBackend

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    backend = backend or LocalBackend()
    result = TuneResult(out)
    with output_lock(out, what=f"auv-cosim tune {spec.name}"):
        _check_folder(out, spec)
        _write_tune_json(out, spec, None, None)
        storage = optuna.storages.JournalStorage(
            optuna.storages.journal.JournalFileBackend(str(out / JOURNAL)))
        study = optuna.create_study(study_name=OPTUNA_STUDY, storage=storage,
                                    direction="minimize", load_if_exists=True)
        dists = {p.name: p.distribution() for p in spec.searched}
        with deferred_interrupts() as stop:
            defaults = _evaluate(spec, {}, out / "defaults", f"{spec.name}-defaults",
                                 "defaults", fmu_dir, backend)
            result.defaults = defaults.value
            if defaults.interrupted or stop.signum:
                stop.acted = True
                result.interrupted = True
            if not result.interrupted and spec.start and not study.trials:
                starts = _start_point(spec, fmu_dir)
                if starts:
                    study.enqueue_trial(starts, user_attrs={"start": True})
            while not result.interrupted:
                # a trial left RUNNING by an interrupted run: evaluate it again (its finished
                # cases are kept in its folder), with the values it was given
                stale = [t for t in study.trials if t.state.name == "RUNNING"]
                # the trials asked so far (an enqueued start point waits to be asked)
                asked = sum(1 for t in study.trials if t.state.name != "WAITING")
                if stale:
                    number, values = stale[0].number, dict(stale[0].params)
                elif asked >= spec.trials:
                    break
                else:
                    study.sampler = _sampler(spec, asked)
                    trial = study.ask(dists)
                    number, values = trial.number, dict(trial.params)
                ev = _evaluate(spec, values, out / "trials" / f"{number:04d}",
                               f"{spec.name}-trial-{number:04d}", f"trial-{number:04d}",
                               fmu_dir, backend)
                if ev.interrupted or stop.signum:
                    stop.acted = True
                    result.interrupted = True
                    break
                for key, v in (("cases", ev.cases), ("ok", ev.ok), ("error", ev.error)):
                    storage.set_trial_user_attr(_trial_id(study, number), key, v)
                if ev.value is None:
                    study.tell(number, state=optuna.trial.TrialState.FAIL)
                else:
                    study.tell(number, ev.value)
                result.ran += 1
                if on_trial is not None:
                    on_trial(_frozen(study.trials[number]))
        result.trials = [_frozen(t) for t in study.trials if t.state.name != "WAITING"]
        done = [t for t in result.trials if t["value"] is not None]
        if done:
            best = min(done, key=lambda t: (t["value"], t["number"]))
            result.best = best
        result.files = _write_outputs(out, spec, result)
    return result


def _trial_id(study: Any, number: int) -> int:
    return study.trials[number]._trial_id


def _write_tune_json(out: Path, spec: TuneSpec, result: Optional[TuneResult],
                     files: Optional[List[Path]]) -> None:
    from orchestrator.core.output import write_json_atomic

    data: Dict[str, Any] = {
        "name": spec.name, "file": str(spec.path) if spec.path else None, "text": spec.text,
        "study": str(spec.study.path), "controller": spec.controller.fmu, "label": spec.label,
        "digest": spec.digest(), "sampler": spec.sampler, "seed": spec.seed,
        "trials": spec.trials, "objective": spec.objective.text(),
        "parameters": {p.name: p.text() for p in spec.params}}
    if result is not None:
        data.update(defaults=result.defaults, best=result.best,
                    finished=sum(1 for t in result.trials if t["state"] in FINISHED))
    write_json_atomic(out / "tune.json", data)


def _write_outputs(out: Path, spec: TuneSpec, result: TuneResult) -> List[Path]:
    files = [out / "trials.csv", out / "convergence.png"]
    _trials_csv(out / "trials.csv", result.trials, spec.searched)
    done = sum(1 for t in result.trials if t["state"] in FINISHED)
    _convergence(out / "convergence.png", result.trials, result.defaults,
                 f"{spec.name}: {spec.label} ({spec.sampler}, seed {spec.seed}), {done} of "
                 f"{spec.trials} trials")
    if result.best is not None:
        b = result.best
        default = ("the untuned controller: " + (f"{result.defaults:.6g}"
                                                 if result.defaults is not None else "-"))
        comment = (f"auv-cosim tune {spec.path}: trial {b['number']}, the best of {done} "
                   f"trials ({spec.sampler}, seed {spec.seed});\nobjective (mean score over "
                   f"the training cases of {spec.study.path}): {b['value']:.6g} ({default}).\n"
                   "A study file takes this table as it is.")
        write_text_atomic(out / "best.toml", toml_table(spec.label, spec.controller,
                                                  spec.full(b["params"]), comment))
        files.append(out / "best.toml")
    _write_tune_json(out, spec, result, files)
    files.append(out / "tune.json")
    return files
