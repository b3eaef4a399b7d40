"""The generated C observer (``hybridcert codegen``) against the numpy observer's ``step``, sample by sample."""

from __future__ import annotations

import functools
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hybridcert.cli import app
from hybridcert.models.parameters import load_params
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure
from hybridcert.models.simulate import simulate
from hybridcert.observer.codegen import HEADER_FILE, SOURCE_FILE, harness_source, write_c_observer
from hybridcert.observer.gainfile import MODE_LABELS, read_gain_document
from hybridcert.observer.packed import pack
from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import cached_plant, default_gain_document

GCC = shutil.which("gcc")
pytestmark = pytest.mark.skipif(GCC is None, reason="gcc is not installed")

CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2"]
COLUMNS = ("T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")

# float build, measured on tip-out, sine and tip-in-out with seeds 0-5 (18 logs): T_hs^ within 0.012 N m of the
# numpy (double) observer where the modes agree, theta_b^ within 3.2e-6 rad; the mode sequence is the same, but in
# one log (sine, seed 5) a float rounding moved one switch (into the traverse) by one sample, and theta_b^ over that
# traverse then differs by one sample's integration (up to 1.8e-4 rad, 0.9 % of the half gap). Hence these tolerances.
# Re-measured with the entry gain schedule, the measured-speed theta_b^ integration with the shaft relaxation and the
# impact evidence (same 18 logs, default options): T_hs^ within 0.017 N m, theta_b^ within 8.3e-7 rad, and no
# switch moved. Re-measured with the back-dated entry into contact (impact_backdate_samples=1, impact_evidence=2.0;
# the 18 logs back-date 53 entries): T_hs^ within 0.013 N m, theta_b^ within 8.3e-7 rad, and no switch moved. The
# tolerances are kept, the shifted ones as the margin for a float rounding that moves a switch. Re-measured with the
# load-rate offset F d0, the impact's reset map and the tyre-load schedule (the default spec's G_loaded, and the
# 1.5 G test schedule of test_load_schedule; same 18 logs): T_hs^ within 0.0083 N m, theta_b^ within 3.1e-7 rad, no
# switch moved (the double build: T_hs^ within 1.8e-11 N m):
FLOAT_T_HS_ATOL_N_M = 0.05
FLOAT_THETA_B_ATOL_RAD = 2e-5  # when every sample's mode agrees
FLOAT_THETA_B_SHIFTED_ATOL_RAD = 5e-4  # when a switch moved by a sample
FLOAT_SWITCH_SHIFT_SAMPLES = 1


@functools.cache
def _gain_file(tmp_root: str) -> Path:
    path = Path(tmp_root) / "gains.yaml"
    write_gain_file(path, default_gain_document())
    return path


def _without_schedule(doc: dict) -> None:
    doc["runtime"].pop("load_schedule_N_m", None)
    for label in MODE_LABELS:
        doc["modes"][label]["estimation_discrete"].pop("G_loaded", None)


def _scheduled(doc: dict) -> None:
    """A test tyre-load schedule (the default spec's may or may not have one): G_loaded = 1.5 G, 150-300 N m."""
    for label in MODE_LABELS:
        est = doc["modes"][label]["estimation_discrete"]
        est["G_loaded"] = (1.5 * np.asarray(est["G"], dtype=float)).tolist()
    doc["runtime"]["load_schedule_N_m"] = [150.0, 300.0]


def _no_offset(doc: dict) -> None:
    doc["runtime"]["load_rate_offset_N_m_per_s"] = 0.0


def _without_inertia(doc: dict) -> None:
    doc.pop("motor_inertia", None)


VARIANTS = {"unscheduled": _without_schedule, "scheduled": _scheduled, "no_offset": _no_offset,
            "no_identification": _without_inertia}


@functools.cache
def _variant_gain_file(tmp_root: str, variant: str) -> Path:
    """The synthesised gain file with one change (:data:`VARIANTS`)."""
    doc = read_gain_document(_gain_file(tmp_root)).to_dict()
    VARIANTS[variant](doc)
    path = Path(tmp_root) / f"gains-{variant}.yaml"
    write_gain_file(path, doc)
    return path


@functools.cache
def _measured(scenario: str, seed: int = 3) -> np.ndarray:
    r = simulate(cached_plant("default"), get_scenario(scenario))
    m = measure(r, load_params().sensors, seed=seed, noise=True)
    return np.column_stack([np.asarray(m.columns[c], dtype=float) for c in COLUMNS])


def build(gain_file: Path, out_dir: Path, real: str, options: ObserverOptions | None = None) -> Path:
    """Generate, compile with the harness, return the executable."""
    write_c_observer(pack(read_gain_document(gain_file), options or ObserverOptions()), out_dir, real=real)
    (out_dir / "harness.c").write_text(harness_source(), encoding="utf-8")
    exe = out_dir / "harness"
    subprocess.run([GCC, *CFLAGS, "-o", str(exe), str(out_dir / SOURCE_FILE), str(out_dir / "harness.c"), "-lm"],
                   check=True, capture_output=True, text=True, timeout=60)
    return exe


def run_c(exe: Path, data: np.ndarray, mode: int = -1) -> np.ndarray:
    res = subprocess.run([str(exe), str(mode)], input=np.ascontiguousarray(data, dtype=np.float64).tobytes(),
                         capture_output=True, check=True, timeout=60)
    return np.frombuffer(res.stdout, dtype=np.float64).reshape(-1, 5)


def run_numpy(gain_file: Path, data: np.ndarray, mode: str | None = None,
              options: ObserverOptions | None = None) -> np.ndarray:
    obs = HybridStateObserver.from_gain_file(gain_file, options)
    obs.reset(mode=mode)
    out = np.empty((data.shape[0], 5))
    for k, row in enumerate(data.tolist()):
        e = obs.step(*row)
        out[k] = (MODE_LABELS.index(e.mode), e.T_hs_N_m, e.theta_b_rad, e.residuals["contact"],
                  e.residuals["traverse"])
    return out


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("codegen")


@pytest.fixture(scope="module")
def gain_file(workdir):
    return _gain_file(str(workdir))


@pytest.fixture(scope="module")
def exe_double(gain_file, workdir):
    return build(gain_file, workdir / "double", "double")


@pytest.fixture(scope="module")
def exe_float(gain_file, workdir):
    return build(gain_file, workdir / "float", "float")


def test_generated_files_are_static(gain_file, workdir):
    out = workdir / "static"
    write_c_observer(pack(read_gain_document(gain_file), ObserverOptions()), out)
    text = (out / SOURCE_FILE).read_text() + (out / HEADER_FILE).read_text()
    assert "malloc" not in text
    n_entry = [len(read_gain_document(gain_file).modes[label].estimation_discrete.entry_gains)
               for label in MODE_LABELS]
    assert min(n_entry) > 0  # the default spec's Kalman design has an entry gain schedule, and it is generated
    assert "static const hc_real ME_ENTRY[3][NE_DIM][" in text and f"#define NE_DIM {max(n_entry)} " in text
    assert "static const int ENTRY_LEN[3] = {" + ", ".join(map(str, n_entry)) + "};" in text
    for line in text.splitlines():  # every file-scope object is a static const
        if line.startswith("static ") and "(" not in line.split("=")[0]:
            assert line.startswith("static const"), line


@pytest.mark.parametrize("scenario", ["tip-out", "sine", "tip-in-out"])
def test_double_build_matches_numpy_step(gain_file, exe_double, scenario):
    data = _measured(scenario)
    ref = run_numpy(gain_file, data)
    got = run_c(exe_double, data)
    assert got.shape == ref.shape
    np.testing.assert_array_equal(got[:, 0], ref[:, 0])  # same mode at every sample
    assert len(set(ref[:, 0].tolist())) >= 2  # the logs do switch
    np.testing.assert_allclose(got[:, 1], ref[:, 1], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[:, 2], ref[:, 2], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[:, 3:], ref[:, 3:], rtol=1e-9, atol=1e-12)


def test_double_build_with_an_initial_mode(gain_file, exe_double):
    data = _measured("tip-out")[:1500]
    ref = run_numpy(gain_file, data, mode="negative_contact")
    got = run_c(exe_double, data, mode=0)
    np.testing.assert_array_equal(got[:, 0], ref[:, 0])
    np.testing.assert_allclose(got[:, 1:3], ref[:, 1:3], rtol=1e-9, atol=1e-9)


def _switches(modes: np.ndarray) -> tuple[list[int], np.ndarray]:
    k = np.flatnonzero(np.diff(modes) != 0) + 1
    return [int(modes[0])] + [int(modes[j]) for j in k], k


def _assert_float_close(got: np.ndarray, ref: np.ndarray) -> None:
    seq_ref, k_ref = _switches(ref[:, 0])
    seq_got, k_got = _switches(got[:, 0])
    assert seq_got == seq_ref
    assert np.max(np.abs(k_got - k_ref)) <= FLOAT_SWITCH_SHIFT_SAMPLES
    same = got[:, 0] == ref[:, 0]
    assert np.count_nonzero(~same) <= FLOAT_SWITCH_SHIFT_SAMPLES * len(k_ref)
    np.testing.assert_allclose(got[same, 1], ref[same, 1], rtol=0, atol=FLOAT_T_HS_ATOL_N_M)
    atol = FLOAT_THETA_B_ATOL_RAD if same.all() else FLOAT_THETA_B_SHIFTED_ATOL_RAD
    np.testing.assert_allclose(got[same, 2], ref[same, 2], rtol=0, atol=atol)


@pytest.mark.parametrize(("scenario", "seed"), [("tip-out", 3), ("sine", 3), ("sine", 5)])
def test_float_build(gain_file, exe_float, scenario, seed):
    """Float: the same mode sequence, every switch within one sample, T_hs^ and theta_b^ within the tolerances."""
    data = _measured(scenario, seed)
    _assert_float_close(run_c(exe_float, data), run_numpy(gain_file, data))


def _recorded_reruns(monkeypatch) -> list[int]:
    """The length of every back-dated re-run the numpy observer makes from now on (in the test's monkeypatch)."""
    reruns: list[int] = []
    rerun_from = HybridStateObserver._rerun_from

    def counted(self, back):
        reruns.append(back)
        rerun_from(self, back)

    monkeypatch.setattr(HybridStateObserver, "_rerun_from", counted)
    return reruns


@pytest.mark.parametrize(("name", "options", "scenario"), [
    ("guard", ObserverOptions(confirm_samples=3, guard_filter_samples=7, retro_date_theta_b=False,
                              guard_theta_margin_rad=0.0, guard_noise_time_constant_samples=50.0), "sine"),
    # the impact back-dating off (a one-row history, never read), over a few samples, and over more samples than
    # the entry gain schedule (10 with the default spec: age then saturates at impact_backdate_samples in C)
    ("backdate0", ObserverOptions(impact_backdate_samples=0), "tip-in-out"),
    ("backdate3", ObserverOptions(impact_backdate_samples=3), "sine"),
    ("backdate12", ObserverOptions(impact_backdate_samples=12), "tip-in-out"),
    # the impact's reset map off: a back-dated entry into contact starts at T_hs^ = 0 (IMPACT_C = 0)
    ("no_impact_torque", ObserverOptions(impact_shaft_torque=False), "tip-out"),
])
def test_double_build_with_other_options(gain_file, workdir, monkeypatch, name, options, scenario):
    """The options are generated constants: non-default ones still reproduce step()."""
    exe = build(gain_file, workdir / f"options-{name}", "double", options)
    data = _measured(scenario)
    reruns = _recorded_reruns(monkeypatch)
    ref = run_numpy(gain_file, data, options=options)
    got = run_c(exe, data)
    np.testing.assert_array_equal(got[:, 0], ref[:, 0])
    np.testing.assert_allclose(got[:, 1:3], ref[:, 1:3], rtol=1e-9, atol=1e-9)
    backdate = pack(read_gain_document(gain_file), options).impact_backdate_samples
    if backdate > 0:  # the back-dated entry into contact is compared, not just generated
        assert reruns and set(reruns) == {backdate}
    else:
        assert not reruns


def test_load_rate_offset(gain_file, workdir, exe_double):
    """The known mean load rate F d0 (the packed matrices' last column, times the constant 1 at the end of vg and
    ve) is generated: the default gain file has one, it changes the estimate by far more than the tolerance, and
    the C build follows the numpy observer (residuals included: the generators carry it too)."""
    gains = read_gain_document(gain_file)
    assert abs(gains.runtime.load_rate_offset_N_m_per_s) > 100.0  # ~315 N m/s with the default parameters and spec
    packed = pack(gains, ObserverOptions())
    assert np.any(packed.Mg[:, -1] != 0) and all(np.any(packed.Me[label][:, -1] != 0) for label in MODE_LABELS)
    data = _measured("tip-out")
    ref = run_numpy(gain_file, data)
    without = run_numpy(_variant_gain_file(str(workdir), "no_offset"), data)
    assert np.max(np.abs(ref[:, 1] - without[:, 1])) > 0.1  # N m: a C build without the offset would fail
    assert np.max(np.abs(ref[:, 3:] - without[:, 3:])) > 1e-3
    got = run_c(exe_double, data)
    np.testing.assert_array_equal(got[:, 0], ref[:, 0])
    np.testing.assert_allclose(got[:, 1:3], ref[:, 1:3], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[:, 3:], ref[:, 3:], rtol=1e-9, atol=1e-12)


def test_impact_reset_map(gain_file, exe_double, monkeypatch):
    """A contact entry confirmed by the impact evidence starts T_hs^ at the impact's shaft torque c omega_rel, on
    the current estimate (``_switch``) and on the re-run's start (``_rerun_from``); the C build does the same."""
    data = _measured("tip-out")
    calls = []
    impact_torque = HybridStateObserver._impact_torque

    def recorded(self, v):
        value = impact_torque(self, v)
        calls.append(value)
        return value

    monkeypatch.setattr(HybridStateObserver, "_impact_torque", recorded)
    ref = run_numpy(gain_file, data)
    assert len(calls) >= 2 and len(calls) % 2 == 0  # (switch, re-run) per back-dated entry
    assert max(abs(v) for v in calls) * HybridStateObserver.from_gain_file(gain_file).packed.guard.S_T_hs > 5.0
    off = run_numpy(gain_file, data, options=ObserverOptions(impact_shaft_torque=False))
    assert np.max(np.abs(ref[:, 1] - off[:, 1])) > 1.0  # N m: a C build resetting to 0 would fail
    got = run_c(exe_double, data)
    np.testing.assert_array_equal(got[:, 0], ref[:, 0])
    np.testing.assert_allclose(got[:, 1:3], ref[:, 1:3], rtol=1e-9, atol=1e-9)


def _schedule_use(gain_file: Path, data: np.ndarray, monkeypatch) -> tuple[int, int]:
    """Samples the numpy observer updates with the steady gain at |T_load^| inside the blend range / above it."""
    counts = [0, 0]
    finish = HybridStateObserver._finish

    def counted(self):
        sched = self.packed.load_schedule
        if sched is not None and self._age >= len(self._Me_entry[self.mode]):
            lam = (abs(self._ve.item(sched.i_T_load)) * sched.S_T_load - sched.low_N_m) / sched.width_N_m
            if lam > 0:
                counts[int(lam >= 1.0)] += 1
        finish(self)

    with monkeypatch.context() as m:
        m.setattr(HybridStateObserver, "_finish", counted)
        run_numpy(gain_file, data)
    return counts[0], counts[1]


def test_load_schedule(workdir, monkeypatch):
    """The steady gain's tyre-load schedule (G_loaded, ``runtime.load_schedule_N_m``) on a test gain file with
    G_loaded = 1.5 G and 150-300 N m: the tip-out's |T_load^| passes through the blend and above it, the schedule
    changes the estimate, and the double and float builds follow the numpy observer."""
    root = str(workdir)
    scheduled, unscheduled = _variant_gain_file(root, "scheduled"), _variant_gain_file(root, "unscheduled")
    assert read_gain_document(scheduled).runtime.load_schedule_N_m == (150.0, 300.0)
    assert read_gain_document(unscheduled).runtime.load_schedule_N_m is None
    data = _measured("tip-out")
    blended, loaded = _schedule_use(scheduled, data, monkeypatch)
    assert blended >= 20 and loaded >= 20
    ref = run_numpy(scheduled, data)
    plain = run_numpy(unscheduled, data)
    assert np.max(np.abs(ref[:, 1] - plain[:, 1])) > 0.1  # N m: a C build ignoring the schedule would fail
    exe = build(scheduled, workdir / "scheduled-double", "double")
    assert "#define HYBRIDCERT_LOAD_SCHEDULE 1 " in (workdir / "scheduled-double" / HEADER_FILE).read_text()
    got = run_c(exe, data)
    np.testing.assert_array_equal(got[:, 0], ref[:, 0])
    np.testing.assert_allclose(got[:, 1:3], ref[:, 1:3], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[:, 3:], ref[:, 3:], rtol=1e-9, atol=1e-12)
    _assert_float_close(run_c(build(scheduled, workdir / "scheduled-float", "float"), data), ref)
    # and a gain file without G_loaded (older files): the schedule is compiled out, G at every load
    exe = build(unscheduled, workdir / "unscheduled-double", "double")
    text = (workdir / "unscheduled-double" / SOURCE_FILE).read_text()
    assert "#define HYBRIDCERT_LOAD_SCHEDULE 0 " in (workdir / "unscheduled-double" / HEADER_FILE).read_text()
    assert "ME_LOADED[3]" not in text
    got = run_c(exe, data)
    np.testing.assert_array_equal(got[:, 0], plain[:, 0])
    np.testing.assert_allclose(got[:, 1:3], plain[:, 1:3], rtol=1e-9, atol=1e-9)


def test_without_motor_inertia(workdir, monkeypatch):
    """A gain file without ``motor_inertia``: the same generator writes the estimator update and the back-dated
    re-run without the identification or the nominal-model estimator, and the double and float builds follow the
    numpy observer on the tip-in-out (with back-dated entries into contact)."""
    gain_file = _variant_gain_file(str(workdir), "no_identification")
    assert read_gain_document(gain_file).motor_inertia is None
    data = _measured("tip-in-out")
    reruns = _recorded_reruns(monkeypatch)
    ref = run_numpy(gain_file, data)
    assert reruns
    exe = build(gain_file, workdir / "no-inertia-double", "double")
    text = (workdir / "no-inertia-double" / SOURCE_FILE).read_text()
    assert "inertia" not in text.lower() and "ven[" not in text and "static void rerun_from(" in text
    got = run_c(exe, data)
    np.testing.assert_array_equal(got[:, 0], ref[:, 0])
    np.testing.assert_allclose(got[:, 1:3], ref[:, 1:3], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[:, 3:], ref[:, 3:], rtol=1e-9, atol=1e-12)
    _assert_float_close(run_c(build(gain_file, workdir / "no-inertia-float", "float"), data), ref)


def test_codegen_command(gain_file, workdir):
    out = workdir / "cli"
    res = CliRunner().invoke(app, ["codegen", str(gain_file), "--out", str(out), "--real", "float"])
    assert res.exit_code == 0, res.output
    assert "typedef float hybridcert_real;" in (out / HEADER_FILE).read_text()
    subprocess.run([GCC, *CFLAGS, "-c", "-o", str(out / "o.o"), str(out / SOURCE_FILE)], check=True, timeout=60)
    bad = CliRunner().invoke(app, ["codegen", str(gain_file), "--out", str(workdir / "cli2"), "--real", "half"])
    assert bad.exit_code != 0
    assert not (workdir / "cli2").exists()
