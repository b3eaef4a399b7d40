"""The Python API (hybridcert/api.py, the lazy names of hybridcert/__init__.py) and its page docs/python-api.md.

The page's ```python blocks run in order in one namespace, in a fresh folder; the numbers the API returns are
those of the gain file it writes; check() turns red on one corrupted number; the array-level functions give the
same results on arrays and on a control.StateSpace.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose, assert_array_equal

import hybridcert as hc
from hybridcert.certificates.bounds import MatrixInputError
from hybridcert.synthesis.structure import StructureInputError

ROOT = Path(__file__).resolve().parents[2]
DOCS_PAGE = ROOT / "docs" / "python-api.md"


@pytest.fixture(scope="module")
def design() -> hc.Design:
    return hc.synthesize()


@pytest.fixture(scope="module")
def gain_path(design, tmp_path_factory) -> Path:
    return design.write(tmp_path_factory.mktemp("api") / "gains.yaml")


@pytest.fixture(scope="module")
def stored(gain_path) -> dict:
    return yaml.safe_load(gain_path.read_text())


# ---------------------------------------------------------------------------------------------------- the package


def test_import_loads_nothing_heavy():
    """``import hybridcert`` in a fresh process loads no solver, no CasADi, no matplotlib and no sub-package; the
    numpy-only names stay numpy-only; dir() lists the API."""
    code = (
        "import sys\n"
        "import hybridcert\n"
        "heavy = ('casadi', 'cvxpy', 'matplotlib', 'control', 'hybridcert.api', 'hybridcert.models',\n"
        "         'hybridcert.synthesis', 'hybridcert.certificates', 'hybridcert.observer')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
        "assert set(hybridcert.__all__) <= set(dir(hybridcert)), 'dir'\n"
        "hybridcert.check, hybridcert.HybridStateObserver, hybridcert.certified_rate_continuous\n"
        "print(sorted(m for m in ('casadi', 'cvxpy', 'matplotlib') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.splitlines() == ["[]", "[]"], out.stdout + out.stderr


def test_lazy_names_resolve_to_their_modules():
    assert set(hc.__all__) - {"__version__"} == set(hc._LAZY)
    for name, module in hc._LAZY.items():
        obj = getattr(hc, name)
        assert sys.modules[module].__dict__[name] is obj
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        hc.not_a_name  # noqa: B018


# ---------------------------------------------------------------------------------------------------- inputs


def test_load_params_forms(tmp_path):
    default = hc.load_params()
    path = tmp_path / "car.yaml"
    path.write_text("driveline:\n  backlash_half_gap_rad: 0.025\n")
    from_file = hc.load_params(path, overrides={"vehicle": {"mass_kg": 1450.0}})
    from_dict = hc.load_params({"driveline": {"backlash_half_gap_rad": 0.025}, "vehicle": {"mass_kg": 1450.0}})
    assert from_file == from_dict != default
    assert from_file.driveline.gear_ratio == default.driveline.gear_ratio
    assert hc.load_params(from_file) is from_file
    with pytest.raises(ValueError, match=r"^overrides: unknown key 'driveline.lash'"):
        hc.load_params(overrides={"driveline": {"lash": 1.0}})


def test_load_spec_forms():
    spec = hc.load_spec({"detection_delay_s": 0.012}, overrides={"min_dwell_s": 0.025})
    assert (spec.detection_delay_s, spec.min_dwell_s) == (0.012, 0.025)
    assert hc.load_spec(spec) is spec
    with pytest.raises(ValueError, match=r"^spec: unknown key 'delay'"):
        hc.load_spec({"delay": 1.0})
    with pytest.raises(ValueError, match="must exceed detection_delay_s"):
        hc.load_spec(overrides={"min_dwell_s": 0.005})


# ---------------------------------------------------------------------------------------------------- the design


def _mode_arrays(entry: dict, summary: dict, time: str) -> dict[str, np.ndarray]:
    det, est = entry[f"detection_{time}"], entry[f"estimation_{time}"]
    return {"W": entry["observable_basis"], "A_o": det["A"], "C_o": det["C"], "L": det["L"], "P_detection": det["P"],
            "A": est["A"], "C": est["C"], "G": est["G"], "P_estimation": summary[time]["P"]}


def test_design_modes_are_the_stored_arrays(design, stored):
    """Every gain, Lyapunov matrix and rate of Design.modes is the number in the written gain file."""
    Ts = stored["sample_time_s"]
    for time, family in (("discrete", design.modes), ("continuous", design.modes_continuous)):
        assert list(family) == ["negative_contact", "traverse", "positive_contact"]
        for label, gains in family.items():
            entry = stored["modes"][label]
            assert (gains.label, gains.time) == (label, time)
            for name, value in _mode_arrays(entry, stored["estimation"], time).items():
                assert_array_equal(getattr(gains, name), np.asarray(value, dtype=float), err_msg=f"{label} {name}")
            det = entry[f"detection_{time}"]
            assert gains.sigma == det["sigma"]
            assert gains.shortest_certified_delay_s == det["shortest_certified_delay_s"]
            est = entry[f"estimation_{time}"]
            assert len(gains.G_entry) == len(est.get("G_entry") or [])
            for G, stored_G in zip(gains.G_entry, est.get("G_entry") or [], strict=True):
                assert_array_equal(G, np.asarray(stored_G))
            if est.get("G_loaded") is None:
                assert gains.G_loaded is None
            else:
                assert_array_equal(gains.G_loaded, np.asarray(est["G_loaded"]))
            if time == "continuous":
                assert gains.detection_rate_per_s == det["rate_per_s"]
                assert gains.detection_contraction is None
                assert gains.estimation_rate_per_s == stored["estimation"]["continuous"]["rate_per_s"]
            else:
                assert gains.detection_contraction == det["contraction"]
                assert_allclose(gains.detection_rate_per_s, -math.log(det["contraction"]) / Ts, rtol=1e-15)
                assert gains.estimation_contraction == stored["estimation"]["discrete"]["contraction"]
    assert_array_equal(np.diag(design.S_x), [stored["scaling"]["states"][n] for n in design.state_names])
    assert_array_equal(np.diag(design.S_y), [stored["scaling"]["outputs"][n] for n in design.output_names])
    assert [r.id for r in design.certificates] == [r["id"] for r in stored["certificates"]]
    assert design.certified and design.failures == ()


def test_design_is_frozen_and_reads_back(design, gain_path):
    with pytest.raises(dataclasses.FrozenInstanceError):
        design.failures = ("x",)
    with pytest.raises(TypeError):
        design.modes["traverse"] = None
    with pytest.raises(ValueError, match="read-only"):
        design.modes["traverse"].L[0, 0] = 1.0
    again = hc.Design.read(gain_path)
    for label, gains in design.modes.items():
        assert_array_equal(again.modes[label].G, gains.G)
    assert again.wall_time_s is None and design.wall_time_s > 0
    document = design.to_document()
    from hybridcert.observer.gainfile import GainDocument

    assert isinstance(document, GainDocument)
    assert document.to_dict() == again.to_document().to_dict()


def test_check_is_green_then_red_on_one_corrupted_number(design, gain_path, stored):
    assert hc.check(gain_path).ok
    assert hc.check(design).ok
    report = hc.check(stored)
    assert report.ok and len(report.results) > len(stored["certificates"])
    assert report.to_dict()["all_hold"] is True
    corrupted = copy.deepcopy(stored)
    index, record = next((i, r) for i, r in enumerate(corrupted["certificates"])
                         if r["id"] == "decay/detection/discrete/traverse")
    record["data"]["P"][0][0] *= 1.5
    red = hc.check(corrupted)
    assert not red.ok
    assert [f.id for f in red.failures] == [stored["certificates"][index]["id"]]
    assert red.failures[0].holds is False


def test_check_against_another_car(gain_path):
    red = hc.check(gain_path, params={"driveline": {"gear_ratio": 9.0}})
    assert not red.ok
    assert {f.kind for f in red.failures} == {"model_consistency"}


def test_infeasible_spec(tmp_path):
    spec = {"convergence_rate_per_s": 5000.0}
    with pytest.raises(hc.SynthesisError, match=r"^spec infeasible: .*dwell time"):
        hc.synthesize(spec=spec)
    uncertified = hc.synthesize(spec=spec, strict=False)
    assert uncertified.failures and not uncertified.certified
    with pytest.raises(hc.SynthesisError, match="no gain file written"):
        uncertified.write(tmp_path / "gains.yaml")
    assert not (tmp_path / "gains.yaml").exists()


def test_verify_and_report(design, gain_path, tmp_path):
    run = hc.verify(design, "tip-in", seed=2, duration_s=1.5, out=tmp_path / "v")
    assert run.passed and run.seed == 2
    assert (tmp_path / "v" / "verification.json").is_file()
    rendered = hc.report(gain_path, tmp_path / "report.html", [run, tmp_path / "v"])
    assert len(rendered.headlines) == 2
    assert rendered.n_check_hold == rendered.n_checks
    assert (tmp_path / "report.html").is_file() and (tmp_path / "report.md").is_file()


# ---------------------------------------------------------------------------------------------------- arrays or sys


@pytest.fixture(scope="module")
def traverse(design):
    return design.modes["traverse"], design.modes_continuous["traverse"]


def _ss(A, C, dt=0, states=None):
    return control.ss(A, np.zeros((A.shape[0], 1)), C, np.zeros((C.shape[0], 1)), dt, states=states)


def test_pbh_same_on_arrays_and_state_space(design):
    for gains in design.modes_continuous.values():
        names = list(design.state_names)
        from_arrays = hc.pbh_observability(gains.A, gains.C, names)
        from_sys = hc.pbh_observability(_ss(gains.A, gains.C, states=names))
        assert from_sys.to_dict() == from_arrays.to_dict()
        for a, b in zip(from_sys.eigenvalues, from_arrays.eigenvalues, strict=True):
            assert_array_equal(a.basis, b.basis)
    traverse = design.modes_continuous["traverse"]
    assert "T_hs_N_m" in hc.pbh_observability(_ss(traverse.A, traverse.C, states=names)).unobservable_states
    with pytest.raises(StructureInputError, match=r"^sys: a discrete-time system"):
        hc.pbh_observability(_ss(traverse.A, traverse.C, dt=0.001))


def test_bounds_same_on_arrays_and_state_space(design, traverse):
    discrete, continuous = traverse
    Ts = design.sample_time_s
    sys_d = _ss(discrete.A_o, discrete.C_o, dt=Ts)
    sys_c = _ss(continuous.A_o, continuous.C_o)
    args_d = (discrete.L, discrete.P_detection)
    args_c = (continuous.L, continuous.P_detection)
    r = hc.certified_contraction_discrete(discrete.A_o, discrete.C_o, *args_d)
    assert hc.certified_contraction_discrete(sys_d, *args_d) == r
    assert hc.certified_contraction_discrete(sys_d, L=discrete.L, P=discrete.P_detection) == r
    assert r <= discrete.detection_contraction
    beta = hc.certified_rate_continuous(continuous.A_o, continuous.C_o, *args_c)
    assert hc.certified_rate_continuous(sys_c, *args_c) == beta
    assert beta >= continuous.detection_rate_per_s
    from hybridcert.certificates import bounds

    assert bounds.continuous_decay_lmi_max_eig(sys_c, *args_c, beta) == bounds.continuous_decay_lmi_max_eig(
        continuous.A_o, continuous.C_o, *args_c, beta)
    assert bounds.discrete_contraction_lmi_max_eig(sys_d, *args_d, r) == bounds.discrete_contraction_lmi_max_eig(
        discrete.A_o, discrete.C_o, *args_d, r)
    kw = {"sigma": discrete.sigma, "initial_error": 5.0, "noise_radius": 1.0}
    delay = hc.detection_delay_bound(discrete.A_o, discrete.C_o, *args_d, sample_time_s=Ts, **kw)
    assert hc.detection_delay_bound(sys_d, *args_d, **kw) == delay
    assert 0 < delay < math.inf
    assert_allclose(delay / Ts, round(delay / Ts), atol=1e-9)  # a whole number of samples
    modes_arrays = [(m.A, m.C, m.G) for m in design.modes.values()]
    modes_sys = [(_ss(m.A, m.C, dt=Ts), m.G) for m in design.modes.values()]
    kw = {"dwell_s": 0.02, "delay_s": 0.01}
    cert = hc.dwell_time_certificate(modes_arrays, discrete.P_estimation, sample_time_s=Ts, **kw)
    assert hc.dwell_time_certificate(modes_sys, discrete.P_estimation, **kw) == cert
    assert cert.time == "discrete" and cert.mu == 1.0 and 0 < cert.rho < math.inf


def test_state_space_errors_name_the_argument(traverse):
    _, continuous = traverse
    sys_c = _ss(continuous.A_o, continuous.C_o)
    with pytest.raises(MatrixInputError, match=r"^sys: a continuous-time system; certified_contraction_discrete"):
        hc.certified_contraction_discrete(sys_c, continuous.L, continuous.P_detection)
    with pytest.raises(MatrixInputError, match=r"^sys: a control.StateSpace holds A and C"):
        hc.certified_rate_continuous(sys_c, continuous.C_o, continuous.L, continuous.P_detection)
    with pytest.raises(MatrixInputError, match=r"^L: expected 3 columns"):
        hc.certified_rate_continuous(sys_c, continuous.L[:, :2], continuous.P_detection)
    with pytest.raises(MatrixInputError, match=r"^P: missing"):
        hc.certified_rate_continuous(continuous.A_o, continuous.C_o, continuous.L)
    with pytest.raises(MatrixInputError, match=r"^sys.C: has non-finite entries"):
        hc.certified_rate_continuous(_ss(continuous.A_o, continuous.C_o * np.nan), continuous.L,
                                     continuous.P_detection)
    with pytest.raises(MatrixInputError, match=r"^A: a TransferFunction"):
        hc.pbh_observability(control.tf([1], [1, 1]), [[1.0]])
    with pytest.raises(MatrixInputError, match=r"^modes\[1\]\.G: missing"):
        hc.dwell_time_certificate([(continuous.A, continuous.C, continuous.G), (continuous.A, continuous.C)],
                                  continuous.P_estimation, dwell_s=0.02, delay_s=0.01)


def test_max_decay_rate_same_on_arrays_and_state_space():
    A, C = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[1.0, 0.0]])
    from_arrays = hc.max_decay_rate(A, C)
    from_sys = hc.max_decay_rate(_ss(A, C))
    assert from_sys.rate_per_s == from_arrays.rate_per_s > 0
    assert_array_equal(from_sys.gain, from_arrays.gain)
    with pytest.raises(MatrixInputError, match="max_decay_rate works in continuous time"):
        hc.max_decay_rate(_ss(A, C, dt=0.1))
    Ad = np.array([[0.9, 0.1], [0.0, 0.9]])
    discrete = hc.min_contraction(_ss(Ad, C, dt=0.1))
    assert discrete.contraction == hc.min_contraction(Ad, C).contraction < 0.9


def test_detection_delay_closed_form():
    """x' = -a x, L = l, P = 1, no noise: ||delta(t)|| = e^(-(a + l) t) e0, so Delta = ln(e0 / sigma) / (a + l)."""
    a, ell, e0, sigma = 2.0, 3.0, 4.0, 0.5
    delay = hc.detection_delay_bound([[-a]], [[1.0]], [[ell]], [[1.0]], sigma=sigma, initial_error=e0)
    assert_allclose(delay, math.log(e0 / sigma) / (a + ell), rtol=1e-12)
    assert hc.detection_delay_bound([[-a]], [[1.0]], [[ell]], [[1.0]], sigma=e0, initial_error=e0) == 0.0
    assert hc.detection_delay_bound([[a]], [[1.0]], [[0.0]], [[1.0]], sigma=sigma, initial_error=e0) == math.inf
    # discrete: r = |a - l| per sample, Delta = ceil(ln(sigma / e0) / ln r) T_s
    delay = hc.detection_delay_bound([[0.9]], [[1.0]], [[0.4]], [[1.0]], sigma=0.6, initial_error=e0,
                                     sample_time_s=0.01)
    assert_allclose(delay, math.ceil(math.log(0.6 / e0) / math.log(0.5)) * 0.01, rtol=1e-12)


def test_dwell_time_closed_form():
    """One scalar mode, P = 1: rho = e^(-beta (D - Delta)) (the window cannot grow a decaying error); a reset
    R = 2 multiplies it by sqrt(mu) = 2; discrete: rho = r^(floor(D / T_s) - ceil(Delta / T_s))."""
    beta, D, delta = 40.0, 0.02, 0.008
    mode = ([[-1.0]], [[1.0]], [[beta - 1.0]])
    cert = hc.dwell_time_certificate([mode], [[1.0]], dwell_s=D, delay_s=delta)
    assert_allclose(cert.rho, math.exp(-beta * (D - delta)), rtol=1e-12)
    assert_allclose(cert.convergence_rate_per_s, beta * (D - delta) / D, rtol=1e-12)
    assert cert.certifies(0.5 * beta * (D - delta) / D) and not cert.certifies(beta)
    reset = hc.dwell_time_certificate([mode], [[1.0]], dwell_s=D, delay_s=delta, resets=[[[2.0]]])
    assert_allclose(reset.rho, 2.0 * cert.rho, rtol=1e-12)
    disc = hc.dwell_time_certificate([([[0.9]], [[1.0]], [[0.4]])], [[1.0]], dwell_s=D, delay_s=delta,
                                     sample_time_s=0.001)
    assert_allclose(disc.rho, 0.5 ** (20 - 8), rtol=1e-12)


# ---------------------------------------------------------------------------------------------------- the docs page


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.MULTILINE | re.DOTALL)


def test_docs_page_runs(tmp_path, monkeypatch):
    """docs/python-api.md's code blocks, in order, in one namespace, in a fresh folder."""
    blocks = python_blocks(DOCS_PAGE.read_text(encoding="utf-8"))
    assert len(blocks) >= 6
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict = {"__name__": "python_api_page"}
    for k, block in enumerate(blocks, start=1):
        exec(compile(block, f"{DOCS_PAGE.name} block {k}", "exec"), namespace)
    assert namespace["design"].certified and namespace["result"].ok and namespace["run"].passed
    assert namespace["estimates"]["T_hs_hat_N_m"].shape == namespace["T_hs"].shape
    assert (tmp_path / "gains.yaml").is_file() and (tmp_path / "measurements.csv").is_file()
    assert (tmp_path / "T_hs.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_readme_links_the_page():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "(docs/python-api.md)" in readme
