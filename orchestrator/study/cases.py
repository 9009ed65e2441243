"""A study's cases: the full factorial of its factors, each checked and named by a digest.

:func:`expand` builds every case's scenario (the base file's TOML with the study's overrides)
and parses it with :func:`orchestrator.scenario.parse_scenario`, no FMU needed; a case that
does not load is a :class:`~orchestrator.study.spec.StudyError` naming the study line that
made it invalid. :func:`check_cases` then resolves each case's FMUs and checks, before
anything runs, that they exist and are usable, that every parameter the study sets exists in
its FMU with a value of its type, and (once per combination of scenario file and FMUs) the
wiring and the base file's parameters (:func:`orchestrator.system.load_system` without
instantiating); it names each case by its digest.

The digest (the case id, 12 hex digits) is the SHA-256 of the resolved scenario
(:meth:`Scenario.to_dict` without the file name) and the SHA-256 of each FMU file, so a case
is the same case whatever its labels, and a rebuilt FMU makes new cases.

Order of the overrides of a case: the base file; the controller table
(``[controllers.<label>]``); ``[set]``; the grid values; the Monte Carlo sample; the seed.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import itertools
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from orchestrator.fmi import FmuFileError, read_fmu
from orchestrator.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from orchestrator.study.model import CONTROLLER, Controller, Study
from orchestrator.study.spec import StudyError
from orchestrator.system import (
    Instance,
    MissingFmuError,
    _article,
    check_parameters,
    load_system,
    resolve_fmu,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["Case", "Override", "check_cases", "digest_of", "expand", "file_digest", "label",
           "prepare"]


@dataclass(frozen=True)
class Override:
    """One value the study gives a scenario key in a case, and where the study says so."""

    key: str
    value: Any
    where: str
    what: str


@dataclass
class Case:
    """One case: its factor values, its scenario and, once checked, its FMUs and id."""

    factors: Dict[str, Any]
    scenario: Scenario
    data: Dict[str, Any]
    overrides: List[Override]
    id: str = ""
    fmus: Dict[str, Path] = field(default_factory=dict)
    fmu_digests: Dict[str, str] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """The factor values as one line (for messages)."""
        return label(self.factors)


def label(factors: Dict[str, Any]) -> str:
    """``scenario=paper, controller=robust, seed=2`` (None values left out)."""
    return ", ".join(f"{k}={v}" for k, v in factors.items() if v is not None)


def _suggest(name: str, options: List[str]) -> str:
    close = difflib.get_close_matches(name, options, n=3)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


# -- building a case ------------------------------------------------------------------------
def _apply(data: Dict[str, Any], ov: Override, base: Scenario) -> None:
    """Write ``ov`` into the scenario TOML ``data``."""
    parts = ov.key.split(".")
    if parts[0] in ("simulation", "verdict"):
        table = data.setdefault(parts[0], {})
        if not isinstance(table, dict):
            raise StudyError(f"{ov.where}: {ov.what} {ov.key!r}: {base.path}: {parts[0]} is not "
                             "a table")
        table[parts[1]] = ov.value
        return
    instances = data.get("instances") or {}
    inst = instances.get(parts[1])
    if not isinstance(inst, dict):
        raise StudyError(f"{ov.where}: {ov.what} {ov.key!r}: the scenario {base.path} has no "
                         f"instance {parts[1]!r}{_suggest(parts[1], list(instances))}; its "
                         f"instances are {', '.join(instances)}")
    if parts[2] in ("fmu", "rate"):
        inst[parts[2]] = ov.value
    else:
        params = inst.setdefault("parameters", {})
        params[parts[3]] = ov.value


def _controller(data: Dict[str, Any], ctrl: Controller, base: Scenario,
                study: Study) -> List[Override]:
    """Put ``ctrl`` into ``data`` (see :class:`~orchestrator.study.spec.Controller`)."""
    loc = study.located
    inst = (data.get("instances") or {}).get(CONTROLLER)
    if not isinstance(inst, dict):
        raise StudyError(f"{ctrl.where}: [controllers.{ctrl.label}]: the scenario {base.path} "
                         f"has no instance {CONTROLLER!r} for the controller to replace")
    own = dict(inst.get("parameters") or {})
    same = inst.get("fmu") == ctrl.fmu
    inherit = same if ctrl.inherit is None else ctrl.inherit
    if inherit and not same:
        raise StudyError(f"{loc.at('controllers', ctrl.label, 'inherit')}: controllers."
                         f"{ctrl.label}: inherit = true keeps the scenario's controller "
                         f"parameters, which are for {inst.get('fmu')!r} ({base.path}), not "
                         f"for {ctrl.fmu!r}; use inherit = false (and carry = [...])")
    what = f"[controllers.{ctrl.label}]"
    out = [Override(f"instances.{CONTROLLER}.fmu", ctrl.fmu, loc.at("controllers", ctrl.label,
                                                                    "fmu"), what)]
    params: Dict[str, Any] = {}
    if inherit:
        params.update(own)
    else:
        for name in ctrl.carry:
            if name in own:
                params[name] = own[name]
                out.append(Override(f"instances.{CONTROLLER}.parameters.{name}", own[name],
                                    loc.at("controllers", ctrl.label, "carry"),
                                    f"{what} carry (from {base.path})"))
    for name, value in ctrl.parameters.items():
        params[name] = value
        out.append(Override(f"instances.{CONTROLLER}.parameters.{name}", value,
                            loc.at("controllers", ctrl.label, "parameters", name), what))
    inst["fmu"] = ctrl.fmu
    inst["parameters"] = params
    return out


def _value(data: Dict[str, Any], key: str) -> Any:
    """The value of a scenario key in ``data`` (None if the file does not set it)."""
    parts = key.split(".")
    node: Any = data
    for p in parts:
        if not isinstance(node, dict) or p not in node:
            return None
        node = node[p]
    return node


def _parse(data: Dict[str, Any], base: Scenario, overrides: List[Override],
           factors: Dict[str, Any], study: Study) -> Scenario:
    """Parse one case's scenario; an error names the override that made it invalid."""
    try:
        return parse_scenario(data, base.path, base.text)
    except ScenarioError as exc:
        text = str(exc)

        def mentions(ov: Override, by_value: bool, by_key: bool) -> bool:
            v = repr(ov.value) in text or (isinstance(ov.value, float) and f"{ov.value:g}" in text)
            k = ov.key.rsplit(".", 1)[-1] in text
            return (v or not by_value) and (k or not by_key)

        culprit = None
        for by_value, by_key in ((True, True), (True, False), (False, True)):
            culprit = next((o for o in reversed(overrides) if mentions(o, by_value, by_key)),
                           None)
            if culprit is not None:
                break
        if culprit is not None:
            raise StudyError(f"{culprit.where}: {culprit.what} {culprit.key} = "
                             f"{culprit.value!r} makes the case ({label(factors)}) invalid: "
                             f"{text}") from None
        raise StudyError(f"{study.scenarios_where}: the case ({label(factors)}) does not load: "
                         f"{text}") from None


def expand(study: Study) -> List[Case]:
    """Every case of ``study``, parsed (see the module notes); ids not yet set.

    Order: scenarios x controllers x grid (file order, last key fastest) x Monte Carlo
    samples x seeds.

    Raises
    ------
    StudyError, ScenarioError
        A base scenario that does not load (its own file and line), or a case made invalid
        by the study (the study's line).
    """
    bases: List[Tuple[Scenario, Dict[str, Any]]] = []
    names: Dict[str, Path] = {}
    for path in study.scenarios:
        try:
            base = load_scenario(path)
        except ScenarioError as exc:
            raise StudyError(f"{study.scenarios_where}: base scenario {path}: {exc}") from None
        if base.name in names:
            raise StudyError(f"{study.scenarios_where}: scenarios {names[base.name]} and {path} "
                             f"have the same name {base.name!r} (the scenario factor's value)")
        names[base.name] = path
        bases.append((base, tomllib.loads(base.text)))
    controllers: List[Optional[Controller]] = list(study.controllers.values()) or [None]
    mc = study.monte_carlo
    samples: List[Optional[int]] = list(range(mc.n)) if mc else [None]
    draws = {i: mc.draw(i) for i in range(mc.n)} if mc else {}
    cases: List[Case] = []
    for base, base_data in bases:
        for ctrl in controllers:
            for combo in itertools.product(*[g.values for g in study.grid]):
                for i in samples:
                    data = copy.deepcopy(base_data)
                    overrides = (_controller(data, ctrl, base, study) if ctrl else [])
                    overrides += [Override(k, v, w, "[set]") for k, (v, w) in study.set.items()]
                    overrides += [Override(g.key, v, g.where, "[grid]")
                                  for g, v in zip(study.grid, combo)]
                    if i is not None:
                        overrides += [Override(d.key, draws[i][d.key], d.where,
                                               f"[monte_carlo] sample {i}")
                                      for d in mc.factors]
                    for ov in overrides:
                        _apply(data, ov, base)
                    factors: Dict[str, Any] = {
                        "scenario": base.name,
                        "controller": ctrl.label if ctrl else _value(
                            data, f"instances.{CONTROLLER}.fmu")}
                    factors.update({g.key: v for g, v in zip(study.grid, combo)})
                    if i is not None:
                        factors["sample"] = i
                        factors.update(draws[i])
                    cases.extend(_seeded(study, base, data, overrides, factors))
    return cases


def _seeded(study: Study, base: Scenario, data: Dict[str, Any], overrides: List[Override],
            factors: Dict[str, Any]) -> List[Case]:
    """The case, or one case per seed (see :class:`~orchestrator.study.spec.Seeds`)."""
    seeds = study.seeds
    if seeds is None:
        return [Case(factors, _parse(data, base, overrides, factors, study), data, overrides)]
    gated = bool(seeds.if_nonzero) and not any(
        _nonzero(_value(data, k)) for k in seeds.if_nonzero)
    if gated:
        f = dict(factors, seed=None)
        return [Case(f, _parse(data, base, overrides, f, study), data, overrides)]
    out = []
    for seed in seeds.values:
        d = copy.deepcopy(data)
        ov = Override(seeds.key, seed, seeds.where, "[seeds]")
        _apply(d, ov, base)
        f = dict(factors, seed=seed)
        out.append(Case(f, _parse(d, base, overrides + [ov], f, study), d, overrides + [ov]))
    return out


def _nonzero(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        return value != 0
    return bool(value)


# -- checking against the FMUs ----------------------------------------------------------------
_SHA: Dict[Tuple[str, float, int], str] = {}


def file_digest(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes (cached by path, modification time and size)."""
    st = Path(path).stat()
    key = (str(Path(path).resolve()), st.st_mtime, st.st_size)
    if key not in _SHA:
        _SHA[key] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return _SHA[key]


def digest_of(scenario: Scenario, fmu_digests: Dict[str, str]) -> str:
    """The case id: 12 hex digits of SHA-256 over the resolved scenario and the FMU digests."""
    d = scenario.to_dict()
    d.pop("file", None)
    text = json.dumps({"scenario": d, "fmus": dict(sorted(fmu_digests.items()))},
                      sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _type_ok(type_: str, value: Any) -> bool:
    return {"Real": lambda x: isinstance(x, (int, float)) and not isinstance(x, bool),
            "Integer": lambda x: isinstance(x, int) and not isinstance(x, bool),
            "Boolean": lambda x: isinstance(x, bool),
            "String": lambda x: isinstance(x, str)}.get(type_, lambda x: True)(value)


def _check_override(ov: Override, case: Case, instances: Dict[str, Instance]) -> None:
    """A parameter the study sets exists in its FMU, is a parameter, has a value of its type."""
    parts = ov.key.split(".")
    if parts[0] != "instances" or len(parts) != 4:
        return
    inst = instances[parts[1]]
    variables = inst.variables
    name = parts[3]
    head = f"{ov.where}: {ov.what} {ov.key}"
    if name not in variables:
        raise StudyError(f"{head}: instance {inst.name!r} ({inst.fmu_path.name}, case "
                         f"{case.label}) has no variable {name!r}"
                         f"{_suggest(name, list(variables))}")
    v = variables[name]
    if v.causality not in ("parameter", "input") or v.variability == "constant":
        raise StudyError(f"{head}: {name!r} of {inst.fmu_path.name} is {_article(v.causality)} "
                         f"{v.causality}, not a parameter")
    if not _type_ok(v.type, ov.value):
        raise StudyError(f"{head} = {ov.value!r} (case {case.label}): expected "
                         f"{_article(v.type)} {v.type} value for {name!r} of "
                         f"{inst.fmu_path.name}")


def _fmu_override(case: Case, instance: str) -> Optional[Override]:
    key = f"instances.{instance}.fmu"
    return next((o for o in reversed(case.overrides) if o.key == key), None)


def check_cases(study: Study, cases: List[Case], fmu_dir: Path) -> None:
    """Check every case against its FMUs and set its FMUs, digests and id (module notes).

    Raises
    ------
    StudyError, ScenarioError
        A missing or unusable FMU, an unknown parameter or a value of the wrong type, bad
        wiring, or two cases that are the same simulation; naming the study line that caused
        it (or the scenario file's, for the base file itself) and the case.
    """
    models: Dict[Path, Any] = {}
    checked = set()
    by_id: Dict[str, Case] = {}
    for case in cases:
        sc = case.scenario
        instances: Dict[str, Instance] = {}
        for name, spec in sc.instances.items():
            ov = _fmu_override(case, name)
            try:
                path = resolve_fmu(spec.fmu, sc, fmu_dir, name)
            except MissingFmuError as exc:
                if ov is None:
                    raise
                detail = str(exc).split(": FMU file ", 1)[-1].split(" (build it", 1)[0]
                raise StudyError(f"{ov.where}: {ov.what}: the FMU {spec.fmu!r} of instance "
                                 f"{name!r} is missing: {detail}"
                                 f"{_built_hint(fmu_dir, spec.fmu)}") from None
            if path not in models:
                try:
                    models[path] = read_fmu(path)
                except FmuFileError as exc:
                    where = ov.where if ov else f"{sc.path}:{spec.line}"
                    raise StudyError(f"{where}: instance {name!r}: {exc}") from None
            instances[name] = Instance(name, path, spec.rate, models[path])
            case.fmus[name] = path
            case.fmu_digests[name] = file_digest(path)
        for ov in case.overrides:
            _check_override(ov, case, instances)
        structure = (str(sc.path), tuple(sorted((n, str(p)) for n, p in case.fmus.items())))
        try:
            if structure not in checked:
                load_system(sc, fmu_dir, instantiate=False)
                checked.add(structure)
            else:
                for inst in instances.values():
                    check_parameters(sc, inst)
        except ScenarioError as exc:
            ov = _fmu_override(case, CONTROLLER)
            if ov is not None and ov.what == "[grid]":
                raise StudyError(f"{ov.where}: {ov.what} {ov.key} = {ov.value!r} (case "
                                 f"{case.label}): {exc}; give each controller FMU its "
                                 "parameters with [controllers.<label>] tables") from None
            raise StudyError(f"{exc} (case {case.label})") from None
        case.id = digest_of(sc, case.fmu_digests)
        if case.id in by_id:
            other = by_id[case.id]
            raise StudyError(f"{study.located.at()}: the cases ({other.label}) and "
                             f"({case.label}) are the same simulation (same scenario and "
                             "FMUs); a factor has no effect there (e.g. seeds without noise: "
                             "see seeds.if_nonzero)")
        by_id[case.id] = case


def _built_hint(fmu_dir: Path, fmu: str) -> str:
    """Why a model identifier has no FMU in ``fmu_dir``, and what to do."""
    if fmu.endswith(".fmu"):
        return ""
    try:
        from fmus.build import SPECS
    except Exception:  # noqa: BLE001 - only a hint
        return ""
    built = [s.model_identifier for s in SPECS]
    if fmu in built:
        return (f" (built by `auv-cosim build`: rebuild {fmu_dir} with `auv-cosim build --out "
                f"{fmu_dir}`, or let `auv-cosim study` build into DIR/fmus)")
    return (f" ({fmu!r} is not one of the FMUs `auv-cosim build` builds: "
            f"{', '.join(built)}{_suggest(fmu, built)}; or give a path to an .fmu)")


def prepare(study: Study, fmu_dir: Path) -> List[Case]:
    """:func:`expand` then :func:`check_cases`: every case, checked, with its id."""
    cases = expand(study)
    check_cases(study, cases, fmu_dir)
    return cases
