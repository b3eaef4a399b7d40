"""The C engine of ``replay`` (observer.c_engine) against the numpy observer's ``run``: every column replay writes
(and the full state estimate) within 1e-9, the same mode at every sample, on the tip-out, the sine, a log with
missing samples and a 600 000-sample log; the library is compiled once and then loaded from its cache (a damaged
entry is rebuilt, concurrent builds are safe); ``replay --engine c|auto|numpy`` and the no-compiler case."""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.models.parameters import load_params
from hybridcert.models.sensors import measure
from hybridcert.models.simulate import simulate
from hybridcert.models.trajectory_io import write_measurements_csv
from hybridcert.observer import c_engine
from hybridcert.observer.c_engine import CEngineError, CObserverEngine, build_library, engine_source
from hybridcert.observer.codegen import HEADER_FILE, SOURCE_FILE, generate
from hybridcert.observer.gainfile import MODE_LABELS
from hybridcert.observer.logs import ESTIMATE_COLUMNS, read_estimates_csv, read_measurement_log
from hybridcert.observer.packed import pack
from hybridcert.observer.runtime import HybridStateObserver, ObserverOptions
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import cached_plant, default_gain_document

pytestmark = pytest.mark.skipif(c_engine.find_compiler() is None, reason="no C compiler")

runner = CliRunner()
ATOL = 1e-9
FLOAT_COLUMNS = ("T_hs_hat_N_m", "theta_b_hat_rad", "residual_contact", "residual_traverse", "x_hat", "T_hs_band_N_m",
                 "T_hs_std_N_m")
LONG_SAMPLES = 600_000


@functools.cache
def _columns(scenario: str, seed: int = 3) -> dict[str, np.ndarray]:
    from hybridcert.models.scenarios import get_scenario

    m = measure(simulate(cached_plant("default"), get_scenario(scenario)), load_params().sensors, seed=seed,
                noise=True)
    return {name: np.asarray(values, dtype=float) for name, values in m.columns.items()}


def _long_columns() -> dict[str, np.ndarray]:
    """600 000 samples: the tip-out and the sine, each with several noise seeds, one after the other (the observer
    runs on across the joins, which are steps in every signal), on one uniform time axis."""
    pieces = [_columns(scenario, seed) for seed in range(4) for scenario in ("tip-out", "sine")]
    signals = [name for name in pieces[0] if name != "t_s"]
    reps = -(-LONG_SAMPLES // sum(len(p["t_s"]) for p in pieces))
    out = {name: np.tile(np.concatenate([p[name] for p in pieces]), reps)[:LONG_SAMPLES] for name in signals}
    out["t_s"] = np.arange(LONG_SAMPLES) * load_params().sensors.sample_time_s
    return out


def _max_differences(ref: dict[str, np.ndarray], got: dict[str, np.ndarray]) -> dict[str, float]:
    return {name: float(np.max(np.abs(np.asarray(got[name]) - np.asarray(ref[name])))) for name in FLOAT_COLUMNS}


def _assert_equal_runs(ref: dict[str, np.ndarray], got: dict[str, np.ndarray]) -> dict[str, float]:
    assert set(got) == set(ref)
    np.testing.assert_array_equal(got["mode_hat"], ref["mode_hat"])  # the same mode at every sample
    np.testing.assert_array_equal(got["held"], ref["held"])
    np.testing.assert_array_equal(got["t_s"], ref["t_s"])
    diffs = _max_differences(ref, got)
    assert all(d <= ATOL for d in diffs.values()), diffs
    return diffs


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("c_engine_cache")


@pytest.fixture(scope="module")
def engine(cache) -> CObserverEngine:
    return CObserverEngine(default_gain_document(), directory=cache)


@pytest.fixture(scope="module")
def gain_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("c_engine_gains") / "gains.yaml"
    write_gain_file(path, default_gain_document())
    return path


def test_source_is_the_generated_step_plus_the_batch_loop():
    """The engine compiles ``hybridcert codegen``'s files unchanged (but for the header's include) and the loop."""
    packed = pack(default_gain_document(), ObserverOptions())
    files = generate(packed)
    source = engine_source(packed)
    assert source.startswith(files[HEADER_FILE])
    assert files[SOURCE_FILE].replace(f'#include "{HEADER_FILE}"', f"/* {HEADER_FILE}: above */") in source
    assert "void hybridcert_observer_run(int initial_mode, long long n," in source
    assert f'#include "{HEADER_FILE}"' not in source


@pytest.mark.parametrize("scenario", ["tip-out", "sine"])
def test_equals_numpy_run(engine, scenario):
    columns = _columns(scenario)
    ref = HybridStateObserver(default_gain_document()).run(columns)
    got = engine.run(columns)
    assert len(set(ref["mode_hat"].tolist())) == 3  # the log crosses the backlash both ways
    _assert_equal_runs(ref, got)


@pytest.mark.parametrize("mode", MODE_LABELS)
def test_initial_mode(engine, mode):
    columns = {name: values[:1500] for name, values in _columns("tip-out").items()}
    observer = HybridStateObserver(default_gain_document())
    observer.reset(mode=mode)
    ref = observer.run(columns)
    got = engine.run(columns, mode=mode)
    assert got["mode_hat"][0] == ref["mode_hat"][0]
    _assert_equal_runs(ref, got)


def test_missing_samples_are_held(engine):
    columns = {name: values.copy() for name, values in _columns("sine").items()}
    columns["T_m_N_m"][[0, 1, 2500]] = np.nan  # before the first valid value: 0, as numpy's hold
    columns["omega_w_rad_s"][3000:3010] = np.nan
    columns["p_FW_Pa"][-1] = np.inf
    ref = HybridStateObserver(default_gain_document()).run(columns)
    got = engine.run(columns)
    assert int(np.count_nonzero(got["held"])) == 14
    _assert_equal_runs(ref, got)


def test_other_options_and_empty_log(cache):
    """Options are generated constants: another set gives another library, still equal to numpy."""
    options = ObserverOptions(confirm_samples=3, guard_filter_samples=7, impact_backdate_samples=3)
    other = CObserverEngine(default_gain_document(), options, directory=cache)
    columns = _columns("sine")
    _assert_equal_runs(HybridStateObserver(default_gain_document(), options).run(columns), other.run(columns))
    empty = other.run({name: values[:0] for name, values in columns.items()})
    assert all(len(values) == 0 for values in empty.values())
    with pytest.raises(ValueError, match="unknown mode"):
        other.run(columns, mode="sideways")


def test_equals_numpy_run_on_600k_samples(engine):
    """Ten minutes at 1 kHz (about 7 s here, most of it numpy's run): no drift, no mode apart."""
    columns = _long_columns()
    ref = HybridStateObserver(default_gain_document()).run(columns)
    got = engine.run(columns)
    assert len(got["t_s"]) == LONG_SAMPLES
    _assert_equal_runs(ref, got)


def test_cache(tmp_path):
    """Compiled once: the second build loads the cached library; a damaged entry is compiled again."""
    packed = pack(default_gain_document(), ObserverOptions())
    _, first = build_library(packed, tmp_path)
    assert first.compiled and first.library.exists() and first.library.with_suffix(".c").exists()
    assert first.library.parent == tmp_path and first.source_sha256[:24] in first.library.name
    _, second = build_library(packed, tmp_path)
    assert not second.compiled and second.library == first.library
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([first.library.name, first.library.stem + ".c"])
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    library = damaged / first.library.name
    library.write_bytes(b"not a shared library")
    _, rebuilt = build_library(packed, damaged)
    assert rebuilt.compiled and rebuilt.library == library and library.stat().st_size > 1000


_BUILD_SCRIPT = """
import sys
from pathlib import Path
from hybridcert.observer.c_engine import CObserverEngine
from hybridcert.observer.gainfile import read_gain_document
engine = CObserverEngine(read_gain_document(sys.argv[1]), directory=Path(sys.argv[2]))
print(engine.build.library)
"""


def test_concurrent_builds(gain_file, tmp_path):
    """Processes building the same library into an empty cache at once all load a whole library."""
    procs = [subprocess.Popen([sys.executable, "-c", _BUILD_SCRIPT, str(gain_file), str(tmp_path)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(3)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err for _, err in outs]
    assert len({out.strip() for out, _ in outs}) == 1
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left


def test_unavailable_without_compiler(monkeypatch, cache):
    monkeypatch.setenv("HYBRIDCERT_CC", "/nonexistent/cc")
    assert c_engine.find_compiler() is None
    with pytest.raises(CEngineError, match="not found"):
        CObserverEngine(default_gain_document(), directory=cache)
    monkeypatch.delenv("HYBRIDCERT_CC")
    monkeypatch.setenv("HYBRIDCERT_COMPILE", "0")
    with pytest.raises(CEngineError, match="disabled"):
        CObserverEngine(default_gain_document(), directory=cache)


# ----------------------------------------------------------------------------------------------------- replay


@pytest.fixture(scope="module")
def log_file(tmp_path_factory) -> Path:
    from hybridcert.models.scenarios import get_scenario

    path = tmp_path_factory.mktemp("c_engine_log") / "measurements.csv"
    write_measurements_csv(path, measure(simulate(cached_plant("default"), get_scenario("tip-out")),
                                         load_params().sensors, seed=3))
    return path


def _replay(gain_file: Path, log_file: Path, out: Path, *extra: str):
    return runner.invoke(cli.app, ["replay", str(gain_file), "--log", str(log_file), "--out", str(out), *extra])


def test_replay_engines_write_the_same_estimates(gain_file, log_file, tmp_path, monkeypatch):
    monkeypatch.setenv("HYBRIDCERT_CACHE_DIR", str(tmp_path / "cache"))
    results = {}
    for engine_name in ("numpy", "c", "auto"):
        result = _replay(gain_file, log_file, tmp_path / engine_name, "--engine", engine_name,
                         "--mode-init", "positive_contact")
        assert result.exit_code == 0, result.stderr
        results[engine_name] = read_estimates_csv(tmp_path / engine_name / "estimates.csv")
        expected = "engine numpy)" if engine_name == "numpy" else "engine C ("
        assert expected in result.stdout, result.stdout
    again = _replay(gain_file, log_file, tmp_path / "again", "--engine", "c")
    assert "engine C (cached library)" in again.stdout, again.stdout  # compiled by the first C replay above
    assert len(list((tmp_path / "cache" / "observer").glob("*.so"))) == 1
    ref = results["numpy"]
    observer = HybridStateObserver.from_gain_file(gain_file)
    observer.reset(mode="positive_contact")
    J_direct = observer.run(read_measurement_log(log_file, observer.packed.sample_time_s).columns)["J_m_hat_kg_m2"]
    assert np.all(np.isfinite(J_direct)) and J_direct[0] != J_direct[-1]  # the fit moved it
    np.testing.assert_array_equal(ref["J_m_hat_kg_m2"], J_direct)
    for engine_name in ("c", "auto"):
        got = results[engine_name]
        np.testing.assert_array_equal(got["mode_hat"], ref["mode_hat"])
        for name in ESTIMATE_COLUMNS:
            if name != "mode_hat":
                np.testing.assert_allclose(got[name], ref[name], rtol=0, atol=ATOL, equal_nan=True, err_msg=name)
        np.testing.assert_allclose(got["J_m_hat_kg_m2"], J_direct, rtol=1e-12, atol=0)
    default = _replay(gain_file, log_file, tmp_path / "default")
    assert default.exit_code == 0 and "engine numpy)" in default.stdout
    assert (tmp_path / "default" / "estimates.csv").read_text() == (tmp_path / "numpy" / "estimates.csv").read_text()


def test_replay_engine_c_without_compiler(gain_file, log_file, tmp_path, monkeypatch):
    monkeypatch.setenv("HYBRIDCERT_CC", "/nonexistent/cc")
    out = tmp_path / "out"
    result = _replay(gain_file, log_file, out, "--engine", "c")
    assert result.exit_code == 2, (result.stdout, result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --engine c: ") and "/nonexistent/cc" in lines[0]
    assert not out.exists() and "Traceback" not in result.stderr
    fallback = _replay(gain_file, log_file, out, "--engine", "auto")
    assert fallback.exit_code == 0, fallback.stderr
    assert "engine numpy (the C engine is unavailable" in " ".join(fallback.stdout.split())
    bad = _replay(gain_file, log_file, tmp_path / "bad", "--engine", "fortran")
    assert bad.exit_code == 2 and bad.stderr.startswith("error: --engine: unknown value 'fortran'")


def test_no_compiler_on_path(monkeypatch):
    """Without HYBRIDCERT_CC, the compiler is looked up on PATH: none there, none found."""
    monkeypatch.delenv("HYBRIDCERT_CC", raising=False)
    monkeypatch.setenv("PATH", os.devnull)
    assert c_engine.find_compiler() is None and "no C compiler found" in (c_engine.unavailable_reason() or "")
    monkeypatch.undo()
    assert shutil.which("gcc") is None or c_engine.find_compiler() is not None


def test_estimate_texts_are_repr():
    """The estimates writer formats a column of few distinct values once per value (by its bits): the text is
    still ``repr`` of every value (0.0 and -0.0 apart, every nan 'nan')."""
    from hybridcert.observer.logs import DEDUPLICATE_MIN_ROWS, _float_texts

    rng = np.random.default_rng(0)
    special = np.array([0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf, 1e16, 1e-5, 5e-324, 0.1, 1.0, 2.0 ** 60])
    n = 3 * DEDUPLICATE_MIN_ROWS
    for values in (special[rng.integers(0, special.size, n)], np.full(n, -0.0), np.full(n, np.nan),
                   rng.standard_normal(n), np.where(rng.random(n) < 0.9, 0.0, rng.standard_normal(n)), special):
        assert _float_texts(values) == [repr(v) for v in values.tolist()]
