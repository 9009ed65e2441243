"""The role map (issue #21 item 1): the tracking domain finds its signals by role, not by name.

* a scenario whose instances are all renamed gives the same numbers, KPIs, verdict and
  figures (the acceptance test of #21);
* roles resolve from ``[roles]``, else from the FMU kind, else from today's names;
* a bad ``[roles]`` table is one line at file:line.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest
from helpers import fmu_dir

from orchestrator.auv.roles import Roles, resolve_roles
from orchestrator.core.scenario import ScenarioError, load_scenario
from orchestrator.run import run_scenario

ROOT = Path(__file__).resolve().parent.parent
LAG = ROOT / "scenarios" / "vehicles" / "lag-0.2.toml"
RENAME = {"plant": "auv", "target": "sonar", "estimator": "ekf", "controller": "antsmc"}


def _renamed(text: str) -> str:
    """The scenario text with every instance renamed (connections, tables, comments alike)."""
    for old, new in RENAME.items():
        text = re.sub(rf"(?<![\w.]){old}(?=[.\]])", new, text).replace(f"instances.{old}",
                                                                      f"instances.{new}")
    return text


def _rows(path: Path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def _canonical(column: str) -> str:
    inst, _, rest = column.partition(".")
    back = {v: k for k, v in RENAME.items()}
    return f"{back.get(inst, inst)}.{rest}" if rest else column


@pytest.mark.fmu
def test_renamed_instances_change_nothing(built_fmus, tmp_path):
    """lag-0.2 (plant, sensor, estimator, controller) with every instance renamed, 20 s.

    The results must be the same values (exact: the same FMUs, the same calls, only the
    instance names differ), the same KPIs and verdict; the figures are drawn for both.
    """
    renamed = tmp_path / "renamed.toml"
    renamed.write_text(_renamed(LAG.read_text()))
    assert "[instances.auv]" in renamed.read_text() and "plant." not in renamed.read_text()
    runs = {}
    for label, path in (("original", LAG), ("renamed", renamed)):
        sc = load_scenario(path, {"stop": 20.0})
        out = tmp_path / label
        res = run_scenario(sc, out, fmu_dir(built_fmus), progress=False, figures=True)
        assert res.status == "completed"
        runs[label] = (out, res.summary)
    (a_dir, a), (b_dir, b) = runs["original"], runs["renamed"]
    assert b["roles"] == {"plant": "auv", "target": "sonar", "estimator": "ekf",
                          "controller": "antsmc"}
    assert a["roles"] == {r: r for r in ("plant", "target", "estimator", "controller")}
    assert a["metrics"] and a["metrics"] == b["metrics"]
    assert a["verdict"] == b["verdict"] and a["delta_0"] == b["delta_0"]
    head_a, rows_a = _rows(a_dir / "results.csv")
    head_b, rows_b = _rows(b_dir / "results.csv")
    assert head_a == [_canonical(c) for c in head_b]
    assert rows_a == rows_b  # the same text: the same doubles
    figs_a = sorted(p.name for p in (a_dir / "figures").glob("*.png"))
    assert figs_a and figs_a == sorted(p.name for p in (b_dir / "figures").glob("*.png"))
    assert json.loads((b_dir / "summary.json").read_text())["roles"]["plant"] == "auv"


def _scenario(tmp_path: Path, instances: str, roles: str = "") -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'connections = []\n{roles}\n[simulation]\nstop = 1.0\nstep = 0.1\n'
                    f"{instances}")
    return path


TWO_CONTROLLERS = """
[instances.vehicle]
fmu = "AuvPlant"
[instances.sensor]
fmu = "TargetSensor"
[instances.a]
fmu = "PidController"
[instances.b]
fmu = "AntsmcController"
"""


def test_roles_resolve_by_table_then_kind_then_name(tmp_path):
    # by kind: one AuvPlant, one TargetSensor; two controllers: ambiguous, none named so
    sc = load_scenario(_scenario(tmp_path, TWO_CONTROLLERS))
    assert resolve_roles(sc) == Roles(plant="vehicle", target="sensor", estimator=None,
                                      controller=None)
    # the table settles it
    sc = load_scenario(_scenario(tmp_path, TWO_CONTROLLERS, '[roles]\ncontroller = "b"'))
    assert resolve_roles(sc).controller == "b"
    # a user's FMU by path, of no known kind: today's name
    user = TWO_CONTROLLERS.replace('fmu = "PidController"', 'fmu = "mine/Other.fmu"')
    user = user.replace("[instances.a]", "[instances.controller]").replace(
        '[instances.b]\nfmu = "AntsmcController"\n', "")
    assert resolve_roles(load_scenario(_scenario(tmp_path, user))).controller == "controller"
    # the model identifiers of a loaded system win over the scenario's fmu values
    sc = load_scenario(_scenario(tmp_path, user))
    ids = {"vehicle": "AuvPlant", "sensor": "TargetSensor", "controller": "SmcController"}
    assert resolve_roles(sc, ids).controller == "controller"


@pytest.mark.parametrize("roles, message", [
    ('[roles]\npilot = "a"', "unknown key 'pilot' in [roles]"),
    ('[roles]\ncontroller = "c"', "roles.controller = 'c' must name an instance"),
    ('[roles]\ncontroller = 3', "roles.controller = 3 must name an instance"),
    ('[roles]\ncontroller = "a"\nplant = "a"', "that instance already plays 'controller'"),
    ("roles = 1", "roles must be a table"),
])
def test_a_bad_roles_table_is_one_line_at_its_line(tmp_path, roles, message):
    path = _scenario(tmp_path, TWO_CONTROLLERS, roles)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    text = str(err.value)
    assert message in text and "\n" not in text
    line = next(i for i, s in enumerate(path.read_text().splitlines(), 1)
                if s.startswith(roles.splitlines()[-1].split("=")[0].strip()))
    assert f"{path}:{line}" in text or (roles == "roles = 1" and f"{path}:" in text)
