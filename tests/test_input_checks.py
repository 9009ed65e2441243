"""Every input checked before anything runs, in bounded time and memory (issue #18 S6, S9-S11,
S16).

Each bad scenario goes through ``auv-cosim run`` (in-process ``main``): status 2, one line on
stderr naming the scenario file and the line of the culprit, no traceback, and no results
folder created (nothing ran). Rows of the issue:

* S6: Integer parameters beyond FMI's 32-bit ``fmi2Integer`` (wrapped silently before), and
  outside the range the FMU declares (Integer min/max are now in the modelDescription);
* S9: a step that cannot count the run (``5e-324``: an OverflowError traceback before);
* S10: NaN, inf and 1e400 parameters, ``p_u = 8`` (even), waypoints that do not parse, a
  ``rate`` beyond the run: caught by the FMU at t = 0 before (exit 1, a results folder);
* S11: a file over the size limit is refused before it is read; 10,000 connections are
  placed by one pass over the text (no search per connection); a 200-character name;
* S16: the algebraic-loop error names the file and the connections' lines.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.core import scenario as scenario_mod
from orchestrator.core.scenario import MAX_FILE_BYTES, ScenarioError, parse_scenario, tomllib

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "scenarios" / "paper.toml").read_text()


def _variant(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _set(text: str, table: str, line: str) -> str:
    """``text`` with ``line`` (``key = value``) in ``[table]``: replacing the key's line there,
    or added at the top of the table."""
    key = line.split("=")[0].strip()
    lines = text.splitlines()
    start = lines.index(f"[{table}]")
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("[")),
               len(lines))
    for i in range(start + 1, end):
        if lines[i].split("=")[0].strip() == key:
            lines[i] = line
            break
    else:
        lines.insert(start + 1, line)
    return "\n".join(lines) + "\n"


def _run(built_fmus, tmp_path, path: Path, capsys) -> tuple:
    out = tmp_path / "results"
    rc = main(["run", str(path), "--fmu-dir", str(built_fmus["AuvPlant"].parent),
               "--no-build", "-q", "--no-figures", "--out", str(out)])
    err = capsys.readouterr().err
    return rc, err, out


CASES = {  # label: (table, line to add, text the message must hold)
    "S6 Integer beyond 32 bits": ("instances.target.parameters", "trajectory = 4294967297",
                                  "outside the 32-bit range of an FMI Integer"),
    "S6 Integer 2**31": ("instances.controller.parameters", "p_u = 2147483648",
                         "outside the 32-bit range of an FMI Integer"),
    "S6 Integer below the declared min": ("instances.target.parameters", "seed = -1",
                                          "outside the range the FMU declares (min = 0"),
    "S10 NaN": ("instances.plant.parameters", "X_u = nan", "must be a finite number"),
    "S10 inf": ("instances.plant.parameters", "X_u = -inf", "must be a finite number"),
    "S10 1e400": ("instances.plant.parameters", "X_u = 1e400", "must be a finite number"),
    "S10 p_u even": ("instances.controller.parameters", "p_u = 8",
                     "parameter p_u = 8 must be a positive odd integer"),
    "S10 open bound": ("instances.plant.parameters", "theta_limit = 1.5707963267948966",
                       "parameter theta_limit = 1.5707963267948966 is outside"),
    "S10 waypoints": ("instances.target.parameters", 'waypoints = "1,2; 3"', "waypoints"),
    "S10 rate": ("instances.controller", "rate = 9223372036854775807",
                 "is more than the run's 60000 steps"),
    "S9 step": ("simulation", "step = 5e-324", "cannot count the run"),
    # issue #32: an ocean current of -1e9 m/s passed and blew up at t = 0
    "current beyond 3 m/s": ("instances.plant.parameters", "V_c_xi = -1e9",
                             "V_c_xi = -1000000000.0: outside the range the FMU declares "
                             "(min = -3.0"),
}


@pytest.mark.fmu
@pytest.mark.parametrize("label", sorted(CASES))
def test_bad_values_are_one_line_at_file_line_before_anything_runs(built_fmus, tmp_path,
                                                                   capsys, label):
    table, line, text = CASES[label]
    source = _set(PAPER, table, line)
    if label == "S10 waypoints":  # checked when the target follows waypoints
        source = _set(source, table, "trajectory = 3")
    path = _variant(tmp_path, source)
    rc, err, out = _run(built_fmus, tmp_path, path, capsys)
    expected_line = source.splitlines().index(line) + 1
    assert rc == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{path}:{expected_line}" in err and text in err, err
    assert not out.exists()  # nothing ran: no results folder


def test_integer_ranges_are_in_the_model_description(built_fmus):
    """The declared Integer ranges reach the modelDescription (a master can check them)."""
    from fmpy import read_model_description

    md = read_model_description(str(built_fmus["TargetSensor"]))
    seed = next(v for v in md.modelVariables if v.name == "seed")
    assert seed.min == "0" and seed.max is None
    md = read_model_description(str(built_fmus["AntsmcController"]))
    mode = next(v for v in md.modelVariables if v.name == "mode")
    assert (mode.min, mode.max) == ("0", "1")


def test_the_current_parameters_have_a_declared_range(built_fmus):
    """|V_c_*| <= 3 m/s reaches the modelDescription of both plants (issue #32)."""
    from fmpy import read_model_description

    for fmu, names in (("AuvPlant", ("V_c_xi", "V_c_eta", "V_c_zeta")),
                       ("Remus100Plant", ("V_c_xi", "V_c_eta", "V_c_zeta"))):
        md = read_model_description(str(built_fmus[fmu]))
        by = {v.name: v for v in md.modelVariables}
        for n in names:
            assert (float(by[n].min), float(by[n].max)) == (-3.0, 3.0), (fmu, n)
    md = read_model_description(str(built_fmus["Remus100Plant"]))
    v_c = next(v for v in md.modelVariables if v.name == "V_c")
    assert (float(v_c.min), float(v_c.max)) == (0.0, 3.0)


def test_the_declared_checks_are_the_adapters():
    """The pre-run checks use each FMU's own cross-parameter check (one definition)."""
    from fmus.antsmc_controller import AntsmcController
    from fmus.auv_plant import AuvPlant
    from fmus.build import SPEC_BY_ID
    from fmus.pid_controller import PidController
    from fmus.smc_controller import SmcController
    from fmus.target_estimator import TargetEstimator
    from fmus.target_sensor import TargetSensor

    for cls in (AuvPlant, TargetSensor, TargetEstimator, AntsmcController, PidController,
                SmcController):
        spec = SPEC_BY_ID[cls.__name__]
        assert spec.check is cls.extra_check and spec.component == cls.COMPONENT
        assert spec.parameters is cls.PARAMETERS


def test_a_file_over_the_limit_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / "huge.toml"
    with open(path, "w") as fh:
        fh.write(PAPER)
        fh.write("#" + "x" * (MAX_FILE_BYTES + 1) + "\n")
    with pytest.raises(ScenarioError, match=f"more than the {MAX_FILE_BYTES} a scenario"):
        scenario_mod.load_scenario(path)


def test_a_long_name_is_refused(tmp_path):
    path = _variant(tmp_path, PAPER.replace('name = "paper"', f'name = "{"n" * 200}"'))
    with pytest.raises(ScenarioError, match=r"bad.toml:\d+: name = 'nnnn.*at most 100 characters"):
        scenario_mod.load_scenario(path)


def test_ten_thousand_connections_are_placed_in_one_pass(monkeypatch):
    """Each connection's line comes from one pass over the text: no search per connection
    (the search made 2,000 connections take 2 s and 10,000 take 58 s)."""
    lines = [f'  "plant.xi -> target.in_{i}",' for i in range(10_000)]
    text = PAPER.replace("connections = [", "connections = [\n" + "\n".join(lines), 1)
    calls = []
    real = scenario_mod._line_of
    monkeypatch.setattr(scenario_mod, "_line_of",
                        lambda *a: calls.append(a) or real(*a))
    sc = parse_scenario(tomllib.loads(text), Path("many.toml"), text)
    assert len(sc.connections) == 10_000 + 20
    assert len(calls) < 20  # a few for the keys, none per connection
    where = {ln.strip(): i for i, ln in enumerate(text.splitlines(), 1)}
    for c in (sc.connections[0], sc.connections[9_999], sc.connections[-1]):
        assert c.line == where[f'"{c}",'], c


@pytest.mark.fmu
def test_an_algebraic_loop_names_the_file_and_the_connections(built_fmus, tmp_path, capsys):
    """Target and an estimator both have direct feed-through: a loop between them (the units
    agree, m into m, so the loop is the first problem found)."""
    text = PAPER.replace('"plant.xi -> target.xi",', '"est.delta -> target.xi",\n'
                         '  "target.delta -> est.delta_meas",', 1)
    text += '\n[instances.est]\nfmu = "TargetEstimator"\n'
    path = _variant(tmp_path, text)
    rc, err, out = _run(built_fmus, tmp_path, path, capsys)
    line = text.splitlines().index('  "est.delta -> target.xi",') + 1
    assert rc == 2 and err.count("\n") == 1, err
    assert "algebraic loop" in err and f"est.delta -> target.xi (line {line})" in err
    assert f"{path}:" in err.split(": algebraic")[0]
    assert not out.exists()
