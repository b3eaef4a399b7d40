"""The C engine and ``hybridcert codegen`` with the motor inertia identified in the traverse (``motor_inertia``):
against the numpy observer's ``run`` every column within 1e-9 and the same mode at every sample, on the tip-out and
the sine with noise, of the default car and of one with an 8 % heavier rotor (the fit moves the estimators' models,
and the back-dated contact entry re-runs the moved models and the nominal-model estimator beside them); the C of
a gain file without the section has none of it; ``hybridcert codegen`` writes C that compiles (double and float)
and whose step follows numpy's."""

from __future__ import annotations

import dataclasses
import functools
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hybridcert.cli import app
from hybridcert.models.parameters import load_params
from hybridcert.models.plant import build_plant
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure
from hybridcert.models.simulate import simulate
from hybridcert.observer import c_engine
from hybridcert.observer.c_engine import CObserverEngine
from hybridcert.observer.codegen import HEADER_FILE, SOURCE_FILE, generate, harness_source
from hybridcert.observer.gainfile import MODE_LABELS
from hybridcert.observer.packed import pack
from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import cached_plant, inertia_synthesis

COMPILER = c_engine.find_compiler()
pytestmark = pytest.mark.skipif(COMPILER is None, reason="no C compiler")

ATOL = 1e-9
J_FACTOR = 1.08  # the heavier rotor's motor inertia against the gain file's
FLOAT_COLUMNS = ("T_hs_hat_N_m", "theta_b_hat_rad", "residual_contact", "residual_traverse", "x_hat", "T_hs_band_N_m",
                 "T_hs_std_N_m", "J_m_hat_kg_m2")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
SIGNALS = ("T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")


def _doc():
    return inertia_synthesis().gains


@functools.cache
def _params(plant: str):
    params = load_params()
    if plant == "heavy":
        params = params.with_overrides({"motor": {"inertia_kg_m2": J_FACTOR * params.motor.inertia_kg_m2}})
    return params


@functools.cache
def _columns(plant: str, scenario: str, seed: int = 3) -> dict[str, np.ndarray]:
    model = cached_plant("default") if plant == "default" else build_plant(_params(plant))
    m = measure(simulate(model, get_scenario(scenario)), _params(plant).sensors, seed=seed, noise=True)
    return {name: np.asarray(values, dtype=float) for name, values in m.columns.items()}


def _numpy_run(columns, options: ObserverOptions | None = None):
    """numpy's run, and each back-dated re-run's length with whether the models had moved off the file's then."""
    observer = HybridStateObserver(_doc(), options)
    reruns: list[tuple[int, bool]] = []
    rerun_from = observer._rerun_from

    def recorded(back):
        reruns.append((back, observer._jm_theta != observer.packed.inertia.theta_nominal))
        rerun_from(back)

    observer._rerun_from = recorded
    return observer, observer.run(columns), reruns


def _assert_equal_runs(ref, got) -> dict[str, float]:
    assert set(got) == set(ref)
    np.testing.assert_array_equal(got["mode_hat"], ref["mode_hat"])
    np.testing.assert_array_equal(got["held"], ref["held"])
    diffs = {name: float(np.max(np.abs(np.asarray(got[name]) - np.asarray(ref[name])))) for name in FLOAT_COLUMNS}
    assert all(d <= ATOL for d in diffs.values()), diffs
    np.testing.assert_allclose(got["J_m_hat_kg_m2"], ref["J_m_hat_kg_m2"], rtol=1e-12, atol=0)
    return diffs


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("c_engine_inertia_cache")


@pytest.fixture(scope="module")
def engine(cache) -> CObserverEngine:
    return CObserverEngine(_doc(), directory=cache)


@pytest.mark.parametrize("plant", ["default", "heavy"])
@pytest.mark.parametrize("scenario", ["tip-out", "sine", "tip-in-out"])
def test_equals_numpy_run(engine, plant, scenario):
    columns = _columns(plant, scenario)
    observer, ref, reruns = _numpy_run(columns)
    got = engine.run(columns)
    assert len(set(ref["mode_hat"].tolist())) == 3  # the log crosses the backlash both ways
    _assert_equal_runs(ref, got)
    assert engine.switch_events == observer.switch_events
    # the fit ran and moved the estimators' models (and the back-dated entry re-ran the moved ones)
    assert observer.inertia_events and all(e["used"] for e in observer.inertia_events)
    J = np.asarray(got["J_m_hat_kg_m2"])
    nominal = _doc().motor_inertia.nominal_kg_m2
    assert J[0] == nominal and J[-1] != nominal
    changes = set((np.flatnonzero(np.diff(J) != 0) + 1).tolist())  # J_m^ moves only at a fit, the traverse's end
    assert changes and changes <= {e["sample"] for e in observer.inertia_events}
    assert reruns and any(moved for _, moved in reruns)
    if plant == "heavy":  # from 7.4 % off to within 2.5 % (the sine's slow crossings weigh little: friction)
        assert abs(J[-1] / _params("heavy").motor.inertia_kg_m2 - 1.0) < 0.025 < abs(nominal / J[-1] - 1.0)
    # the moved models change the estimate by far more than the tolerance (against the C observer of the file's
    # own model, while the automaton, which reads the estimate of J_m^, decides the same modes)
    plain = CObserverEngine(dataclasses.replace(engine.packed, inertia=None), directory=engine.build.library.parent)
    plain = plain.run(columns)
    apart = np.flatnonzero(plain["mode_hat"] != got["mode_hat"])
    same = slice(0, int(apart[0]) if apart.size else len(J))
    assert same.stop > min(changes)  # past the first fit
    d = np.abs(got["T_hs_hat_N_m"] - plain["T_hs_hat_N_m"])[same]
    assert d.max() > (1.0 if plant == "heavy" else 0.01)  # N m: the moved models do change the estimate


@pytest.mark.parametrize("backdate", [0, 3])
def test_other_backdating(cache, backdate):
    """The back-dated re-run over three samples (the entry schedule's matrices, moved and nominal), and none: the
    impact's reset map then stays on both estimators (the re-run overwrites it otherwise)."""
    options = ObserverOptions(impact_backdate_samples=backdate)
    columns = _columns("heavy", "tip-in-out")
    observer, ref, reruns = _numpy_run(columns, options)
    if backdate:
        assert reruns and {back for back, _ in reruns} == {backdate} and any(moved for _, moved in reruns)
    else:
        assert not reruns and any(e["mechanism"].startswith("impact") for e in observer.switch_events)
    _assert_equal_runs(ref, CObserverEngine(_doc(), options, directory=cache).run(columns))


@pytest.mark.parametrize(("trim_start", "trim_end"), [(0, 0), (0, 1), (7, 3)])
def test_other_trims(cache, trim_start, trim_end):
    """The fit's delay line at its edges (no trim; a one-sample delay) and longer trims: the packed value's
    constants, as numpy and C take them."""
    packed = pack(_doc(), ObserverOptions())
    inertia = dataclasses.replace(packed.inertia, trim_start=trim_start, trim_end=trim_end)
    packed = dataclasses.replace(packed, inertia=inertia)
    columns = _columns("heavy", "tip-in-out")
    observer = HybridStateObserver(packed)
    ref = observer.run(columns)
    assert all(e["used"] for e in observer.inertia_events)
    _assert_equal_runs(ref, CObserverEngine(packed, directory=cache).run(columns))


def test_initial_mode_and_missing_samples(engine):
    columns = {name: values.copy() for name, values in _columns("heavy", "tip-out").items()}
    columns["omega_m_rad_s"][3000:3010] = np.nan  # held, in and around the traverse
    columns["T_m_N_m"][2500] = np.nan
    observer = HybridStateObserver(_doc())
    observer.reset(mode="positive_contact")
    ref = observer.run(columns)
    _assert_equal_runs(ref, engine.run(columns, mode="positive_contact"))


def test_without_the_section(cache):
    """A gain file without ``motor_inertia``: none of it in the generated C, and J_m^ NaN as numpy's."""
    packed = pack(_doc(), ObserverOptions())
    plain = dataclasses.replace(packed, inertia=None)
    for text in generate(plain).values():
        assert "inertia" not in text.lower() and "ven[" not in text and "J_m_hat" not in text
    files = generate(packed)
    assert "#define HYBRIDCERT_MOTOR_INERTIA 1 " in files[HEADER_FILE]
    assert "hybridcert_real J_m_hat_kg_m2;" in files[HEADER_FILE]
    columns = {name: values[:2000] for name, values in _columns("default", "tip-out").items()}
    got = CObserverEngine(plain, directory=cache).run(columns)
    ref = HybridStateObserver(plain).run(columns)
    assert np.all(np.isnan(got["J_m_hat_kg_m2"])) and np.all(np.isnan(ref["J_m_hat_kg_m2"]))
    np.testing.assert_array_equal(got["mode_hat"], ref["mode_hat"])


def test_codegen_command_writes_compilable_c(tmp_path):
    """``hybridcert codegen`` on a gain file with the section: C99 that compiles warning-free in double and float,
    and the double step (the harness) follows numpy's step on the heavier rotor's tip-out."""
    gain_file = tmp_path / "gains.yaml"
    write_gain_file(gain_file, _doc())
    data = np.column_stack([_columns("heavy", "tip-out")[name] for name in SIGNALS])
    exe = {}
    for real in ("double", "float"):
        out = tmp_path / real
        res = CliRunner().invoke(app, ["codegen", str(gain_file), "--out", str(out), "--real", real])
        assert res.exit_code == 0, res.output
        assert "#define HYBRIDCERT_MOTOR_INERTIA 1 " in (out / HEADER_FILE).read_text()
        (out / "harness.c").write_text(harness_source(), encoding="utf-8")
        exe[real] = out / "harness"
        subprocess.run([*COMPILER, *CFLAGS, "-o", str(exe[real]), str(out / SOURCE_FILE), str(out / "harness.c"),
                        "-lm"], check=True, capture_output=True, text=True, timeout=120)
    res = subprocess.run([str(exe["double"]), "-1"], input=np.ascontiguousarray(data).tobytes(),
                         capture_output=True, check=True, timeout=60)
    got = np.frombuffer(res.stdout, dtype=np.float64).reshape(-1, 5)
    observer = HybridStateObserver(_doc())
    ref = np.array([(MODE_LABELS.index(e.mode), e.T_hs_N_m, e.theta_b_rad, e.residuals["contact"],
                     e.residuals["traverse"]) for e in (observer.step(*row) for row in data.tolist())])
    assert observer.inertia_events and observer.motor_inertia_kg_m2 != _doc().motor_inertia.nominal_kg_m2
    np.testing.assert_array_equal(got[:, 0], ref[:, 0])
    np.testing.assert_allclose(got[:, 1:3], ref[:, 1:3], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[:, 3:], ref[:, 3:], rtol=1e-9, atol=1e-12)
