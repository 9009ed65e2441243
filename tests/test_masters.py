"""Three independent masters on one exported system: ours (Jacobi), fmpy's simulate_ssp, libcosim.

The paper's scenario, 5 s at h = 0.01 s, Jacobi, exported as SSP 1.0 and run in
``fmpy.ssp.simulation.simulate_ssp`` and in libcosim; our master runs the scenario itself.
fmpy's limitations found on the way (orchestrator/interop/fmpy_ssp_run.py, docs/controller-fmu.md
"Three masters") are pinned by strict xfails, each with the workaround next to it.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from helpers import fmpy_start_run, fmu_dir, master_run, max_rel_diff

from components import controller
from orchestrator.core.scenario import load_scenario, resolve_scenario_path
from orchestrator.interop.export import export
from orchestrator.interop.fmpy_ssp_run import (
    binding_parameter_set,
    run_fmpy_ssp,
    without_unconnected_inputs,
)

pytestmark = pytest.mark.fmu

STOP = 5.0
STEP = 0.01
# Same FMUs, same (Jacobi) algorithm: the masters differ only in the communication points they
# pass, t0 + k h (ours), an accumulated sum (fmpy, which leaves t0 + k h after 6 steps) and
# integer nanoseconds (libcosim), an ulp or so apart. Measured: 7.4e-12 (fmpy), 1.5e-11
# (libcosim), 3.9e-12 (fmpy against our master started as fmpy starts); relative to
# max(1, |value|) over every Real output.
ROUND_OFF = 1e-9
# A different system (one more step of delay on a connection, or the first step on zero
# inputs) differs by orders of magnitude more than this (the zero start: 1.6e4).
DIFFERENT = 1e-3


@pytest.fixture(scope="module")
def paper(built_fmus, tmp_path_factory):
    """The paper's scenario (Jacobi, 5 s, every step recorded), its run in our master, its SSP."""
    sc = load_scenario("paper", {"stop": STOP, "scheme": "jacobi", "record_interval": STEP})
    rec = master_run(built_fmus, sc)
    path = export(sc, "ssp", tmp_path_factory.mktemp("masters") / "paper.ssp",
                  fmu_dir(built_fmus))
    integers = {f"controller.{v.name}" for v in controller.OUTPUTS if v.type != "Real"}
    cols = [c for c in rec.columns if c != "time" and c not in integers]  # Real outputs
    return SimpleNamespace(scenario=sc, rec=rec, path=path, cols=cols)


@pytest.fixture(scope="module")
def fmpy_run(paper):
    """The SSP in simulate_ssp with the workarounds (orchestrator/interop/fmpy_ssp_run.py)."""
    return run_fmpy_ssp(paper.path, STOP, STEP, paper.cols)


@pytest.fixture(scope="module")
def fmpy_zero_start(paper):
    """The same, but with fmpy's own start (every input 0.0 during the first step)."""
    return run_fmpy_ssp(paper.path, STOP, STEP, paper.cols, propagate=False)


def test_fmpy_agrees_with_our_jacobi_master(paper, fmpy_run):
    assert fmpy_run.steps == round(STOP / STEP)
    assert fmpy_run.times[paper.cols[0]][0] == pytest.approx(STEP)
    assert max_rel_diff(paper.rec, fmpy_run.times, fmpy_run.columns, paper.cols) < ROUND_OFF


def test_three_masters_agree_to_round_off(paper, fmpy_run):
    """Ours (Jacobi), fmpy's simulate_ssp (with the workarounds) and libcosim, same SSP."""
    pytest.importorskip("libcosimpy.CosimExecution",
                        reason="libcosimpy has wheels for Linux x86_64, Python >= 3.10")
    from orchestrator.interop.libcosim_run import run_libcosim

    fm = fmpy_run
    lc = run_libcosim(paper.path, STOP, STEP, paper.cols)
    assert len(lc.times[paper.cols[0]]) >= round(STOP / STEP)
    assert max_rel_diff(paper.rec, fm.times, fm.columns, paper.cols) < ROUND_OFF
    assert max_rel_diff(paper.rec, lc.times, lc.columns, paper.cols) < ROUND_OFF
    # fmpy against libcosim directly, on the points both have (t_1 ... )
    worst = 0.0
    for c in paper.cols:
        n = min(len(fm.times[c]), len(lc.times[c]) - 1)
        assert n >= round(STOP / STEP) - 1
        assert np.allclose(lc.times[c][1:n + 1], fm.times[c][:n], rtol=0, atol=1e-9)
        a, b = np.array(fm.columns[c][:n]), np.array(lc.columns[c][1:n + 1])
        worst = max(worst, float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(a)))))
    assert worst < ROUND_OFF


def test_fmpys_own_start_is_our_jacobi_on_zero_inputs(built_fmus, paper, fmpy_zero_start):
    """simulate_ssp's start (no propagation, every input 0.0 in the first step), reproduced.

    fmpy run without the propagation workaround agrees to round-off with our Jacobi master
    started the same way (helpers.FmpyStartMaster), so its stepping is exactly our Jacobi
    step; against the propagated start it is a different trajectory.
    """
    fm = fmpy_zero_start
    ours = fmpy_start_run(built_fmus, paper.scenario)
    assert max_rel_diff(ours, fm.times, fm.columns, paper.cols) < ROUND_OFF
    assert max_rel_diff(paper.rec, fm.times, fm.columns, paper.cols) > DIFFERENT


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="fmpy 0.3.32 simulate_ssp sets every input to 0.0 for the first step "
                   "instead of its source's initial output (no initial propagation)")
def test_fmpy_starts_from_the_initial_outputs(paper, fmpy_zero_start):
    fm = fmpy_zero_start
    assert max_rel_diff(paper.rec, fm.times, fm.columns, paper.cols) < ROUND_OFF


def _connection_pairs(ssp) -> set:
    from fmpy.ssp.ssd import get_connections, read_ssd

    return {(f"{a.parent.name}.{a.name}", f"{b.parent.name}.{b.name}")
            for a, b in get_connections(read_ssd(str(ssp)).system)}


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="fmpy 0.3.32 get_connections wires an unconnected input connector to "
                   "the source of the input declared before it (FMPy issue #690)")
def test_fmpy_leaves_unconnected_inputs_alone(paper):
    expected = {(f"{c.src}.{c.src_var}", f"{c.dst}.{c.dst_var}")
                for c in paper.scenario.connections}
    assert _connection_pairs(paper.path) == expected  # also plant.tau_eu <- controller.tau_r


def test_without_unconnected_inputs_fmpy_reads_the_connections(paper, tmp_path):
    """The workaround: a copy without the unconnected input connectors (same system in SSP)."""
    expected = {(f"{c.src}.{c.src_var}", f"{c.dst}.{c.dst_var}")
                for c in paper.scenario.connections}
    wrong = _connection_pairs(paper.path) - expected
    unconnected = ("tau_eu", "tau_ev", "tau_ew", "tau_eq", "tau_er",
                   "V_c_xi_in", "V_c_eta_in", "V_c_zeta_in")  # the current from inputs (#19)
    # and the controller's estimator inputs (est_valid, sd_*) and delivered forces (tau_*_del,
    # R4''), unconnected in the paper's case
    diag = ("est_valid", "sd_delta", "sd_alpha", "sd_beta", "tau_u_del", "tau_q_del",
            "tau_r_del")
    assert wrong == ({("controller.tau_r", f"plant.{n}") for n in unconnected}
                     | {("plant.theta", f"controller.{n}") for n in diag})
    copy = tmp_path / "connected.ssp"
    assert without_unconnected_inputs(paper.path, copy) == len(unconnected) + len(diag)
    assert _connection_pairs(copy) == expected


@pytest.fixture(scope="module")
def moved_start(built_fmus, tmp_path_factory):
    """The paper's system with the plant starting at xi = 50 m (the default is 95 m)."""
    text = resolve_scenario_path("paper").read_text().replace("xi_0 = 95.0", "xi_0 = 50.0")
    assert "xi_0 = 50.0" in text
    folder = tmp_path_factory.mktemp("moved")
    src = folder / "moved.toml"
    src.write_text(text)
    sc = load_scenario(src, {"stop": 0.1, "scheme": "jacobi"})
    return export(sc, "ssp", folder / "moved.ssp", fmu_dir(built_fmus))


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="fmpy 0.3.32 simulate_ssp applies only its parameter_set argument, "
                   "never the SSD's ParameterBindings (.ssv)")
def test_fmpy_applies_the_parameter_bindings(moved_start):
    fm = run_fmpy_ssp(moved_start, 0.1, STEP, ["plant.xi"], bindings=False)
    assert fm.columns["plant.xi"][0] == pytest.approx(50.0, abs=0.1)  # it starts at 95


def test_the_bindings_as_parameter_set(moved_start):
    """The workaround: the SSD's own bindings passed as ``parameter_set``."""
    pset = binding_parameter_set(moved_start)
    values = {p.name: p.value for p in pset.parameters}
    assert values["plant.xi_0"] == 50.0 and values["controller.p_u"] == 9
    assert isinstance(values["controller.p_u"], int)
    fm = run_fmpy_ssp(moved_start, 0.1, STEP, ["plant.xi"])
    assert fm.columns["plant.xi"][0] == pytest.approx(50.0, abs=0.1)


class _Recording:
    def __init__(self):
        self.calls = []

    def setBoolean(self, vrs, values):  # noqa: N802 - fmpy's FMU2Slave method name
        self.calls.append(list(values))


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="fmpy 0.3.32 set_value sets a Boolean to `value != 0.0`, True for the "
                   ".ssv text 'false'")
def test_fmpy_sets_a_false_boolean_parameter_false():
    from fmpy.ssp.simulation import set_value

    fmu = _Recording()
    comp = SimpleNamespace(fmu=fmu, variables={"b": SimpleNamespace(type="Boolean",
                                                                    valueReference=0)})
    set_value(comp, "b", "false")  # the value text read_ssv gives simulate_ssp
    assert fmu.calls == [[False]]


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="fmpy 0.3.32 simulate_ssp accumulates time += step_size and steps "
                   "while time < stop_time: ten 0.01 s steps sum to 0.09999999999999999")
def test_fmpy_takes_whole_steps_to_the_stop_time(paper):
    from fmpy.ssp.simulation import simulate_ssp

    rows = simulate_ssp(str(paper.path), stop_time=0.1, step_size=STEP,
                        parameter_set=binding_parameter_set(paper.path))
    assert len(rows) == 10  # 11: one step past 0.1 s


def test_run_fmpy_ssp_refuses_what_it_cannot_run(paper):
    from orchestrator.interop.fmpy_ssp_run import FmpySspError

    with pytest.raises(FmpySspError, match="not a whole number of 0.01 s steps"):
        run_fmpy_ssp(paper.path, 0.015, STEP)
    with pytest.raises(FmpySspError, match="no connector plant.nope"):
        run_fmpy_ssp(paper.path, 0.02, STEP, ["plant.xi", "plant.nope"])
