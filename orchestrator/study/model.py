"""A checked study: its base scenarios and factors (built by :mod:`orchestrator.study.spec`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from orchestrator.study.locate import Located

__all__ = ["CONTROLLER", "Controller", "Distribution", "GridFactor", "MonteCarlo", "Seeds",
           "Study"]

CONTROLLER = "controller"  # the instance a [controllers.<label>] table replaces


@dataclass
class Controller:
    """One ``[controllers.<label>]`` table: the controller FMU and its parameter table.

    ``inherit`` (default: True when ``fmu`` is the base scenario's controller FMU): start from
    the scenario's ``[instances.controller.parameters]`` and apply ``parameters`` on top;
    False: ``parameters`` replace that table, keeping only the keys named in ``carry`` (when
    the scenario has them: e.g. the stand-off range ``delta_0``, the limits ``tau_*_max``).
    """

    label: str
    fmu: str
    parameters: Dict[str, Any]
    inherit: Optional[bool]
    carry: Tuple[str, ...]
    where: str


@dataclass
class GridFactor:
    """A scenario key and the values it takes (one factor of the full factorial)."""

    key: str
    values: List[Any]
    where: str


@dataclass
class Distribution:
    """A Monte Carlo factor: a scenario key and its distribution (:data:`DISTRIBUTIONS`)."""

    key: str
    kind: str
    args: Dict[str, Any]
    where: str

    def sample(self, rng: Any) -> Any:
        """One value drawn with ``rng`` (a :class:`random.Random`)."""
        a = self.args
        if self.kind == "uniform":
            return a["low"] + (a["high"] - a["low"]) * rng.random()
        if self.kind == "loguniform":
            lo, hi = math.log(a["low"]), math.log(a["high"])
            return math.exp(lo + (hi - lo) * rng.random())
        if self.kind == "choice":
            values = a["values"]
            return values[min(int(rng.random() * len(values)), len(values) - 1)]
        lo, hi = a.get("min", -math.inf), a.get("max", math.inf)
        while True:  # truncated by resampling (its mass is >= MIN_TRUNCATED_MASS, checked)
            x = rng.normalvariate(a["mean"], a["std"])
            if lo <= x <= hi:
                return x


@dataclass
class MonteCarlo:
    """``n`` samples; sample i of factor k is drawn from ``Random(f"{seed}/{key}/{i}")``."""

    n: int
    seed: int
    factors: List[Distribution]
    where: str

    def draw(self, i: int) -> Dict[str, Any]:
        """Sample ``i``: key -> value (independent of ``n`` and of the other factors)."""
        import random

        return {d.key: d.sample(random.Random(f"{self.seed}/{d.key}/{i}"))
                for d in self.factors}


@dataclass
class Seeds:
    """The noise seed as a factor: ``key`` takes each of ``values``.

    With ``if_nonzero``, only in the cases where one of those keys is non-zero (the scenario's
    value after every other override); the others run once, with their own seed.
    """

    key: str
    values: List[int]
    if_nonzero: Tuple[str, ...]
    where: str


@dataclass
class Study:
    """A checked study file (see the module notes)."""

    name: str
    path: Optional[Path]
    text: str
    scenarios: List[Path]
    scenarios_where: str
    set: Dict[str, Tuple[Any, str]] = field(default_factory=dict)  # key -> (value, where)
    controllers: Dict[str, Controller] = field(default_factory=dict)
    grid: List[GridFactor] = field(default_factory=list)
    monte_carlo: Optional[MonteCarlo] = None
    seeds: Optional[Seeds] = None
    description: str = ""
    #: the report's reference controller (its paired differences; default the first one)
    reference: Optional[str] = None

    @property
    def located(self) -> Located:
        """The file and its text, for ``file:line``."""
        return Located(self.path, self.text)

    def factor_columns(self) -> List[str]:
        """Names of the factor columns of kpis.csv, in order."""
        cols = ["scenario", "controller"] + [g.key for g in self.grid]
        if self.monte_carlo is not None:
            cols += ["sample"] + [d.key for d in self.monte_carlo.factors]
        if self.seeds is not None:
            cols.append("seed")
        return cols

    def size(self) -> int:
        """Number of cases before the ``if_nonzero`` rule of the seeds."""
        n = len(self.scenarios) * max(1, len(self.controllers))
        for g in self.grid:
            n *= len(g.values)
        if self.monte_carlo is not None:
            n *= self.monte_carlo.n
        if self.seeds is not None:
            n *= len(self.seeds.values)
        return n


