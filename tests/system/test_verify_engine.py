"""``hybridcert verify --engine c``: the same verification.json as numpy (every number to 1e-9 relative, every
verdict, the switch mechanisms) on the tip-out and the sine with and without noise, the same Monte Carlo on a
process pool and on a Dask worker process (the C engine compiled once by the parent, loaded by the workers from
the cache); the engine is recorded; without a compiler ``--engine c`` is one ``error:`` line and exit code 2, and
``auto`` runs numpy and says why."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.observer import c_engine
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import default_gain_document

runner = CliRunner()
needs_compiler = pytest.mark.skipif(c_engine.find_compiler() is None, reason="no C compiler")

RTOL = 1e-9
"""Numbers agree when ``|a - b| <= RTOL max(1, |a|, |b|)`` (the engines differ by the summation order only)."""
RECORDED = {"engine", "engine_note", "wall_time_s"}
"""Keys that say how the run went, not what it measured (left out of the comparison)."""


@pytest.fixture(scope="module")
def gain_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("verify_engine_gains") / "gains.yaml"
    write_gain_file(path, default_gain_document())
    return path


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HYBRIDCERT_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "verify_engine_cache"))


def differences(a: Any, b: Any, path: str = "") -> list[str]:
    """Where two JSON documents differ: a key, a length, a value, or a number beyond :data:`RTOL`."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}/{k}: on one side only" for k in sorted(set(a) ^ set(b)) if k not in RECORDED]
        for k in sorted(set(a) & set(b) - RECORDED):
            out += differences(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} against {len(b)} entries"]
        return [d for k, (x, y) in enumerate(zip(a, b, strict=True)) for d in differences(x, y, f"{path}[{k}]")]
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool) and not isinstance(b, bool):
        close = a == b or (math.isfinite(a) and math.isfinite(b) and abs(a - b) <= RTOL * max(1.0, abs(a), abs(b)))
        return [] if close else [f"{path}: {a!r} against {b!r}"]
    return [] if a == b else [f"{path}: {a!r} against {b!r}"]


def _verify(gain_file: Path, out: Path, *extra: str):
    return runner.invoke(cli.app, ["verify", str(gain_file), "--out", str(out), *extra])


def _json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text(encoding="utf-8"))


def test_differences_finds_what_differs():
    assert differences({"a": 1.0, "engine": "c"}, {"a": 1.0 + 1e-12, "engine": "numpy"}) == []
    assert differences({"a": 1.0}, {"a": 1.0 + 1e-6}) == ["/a: 1.0 against 1.000001"]
    assert differences({"v": "holds", "x": [1]}, {"v": "violated", "x": [1, 2]}) == [
        "/v: 'holds' against 'violated'", "/x: 1 against 2 entries"]


@needs_compiler
@pytest.mark.parametrize("scenario", ["tip-out", "sine"])
@pytest.mark.parametrize("noise", ["--noise", "--no-noise"])
def test_verify_engines_write_the_same_verification(gain_file, tmp_path, scenario, noise):
    documents = {}
    for engine in ("numpy", "c"):
        result = _verify(gain_file, tmp_path / engine, "--scenario", scenario, noise, "--engine", engine)
        assert result.exit_code == 0, result.output
        documents[engine] = _json(tmp_path / engine / "verification.json")
        assert documents[engine]["engine"] == engine and "engine_note" not in documents[engine]
        if engine == "c":
            assert "observer engine: c (the generated C step)" in result.stdout
    ref, got = documents["numpy"], documents["c"]
    assert differences(ref, got) == []
    assert [c["verdict"] for c in got["certificates"]] == [c["verdict"] for c in ref["certificates"]]
    mechanisms = [t["mechanism"] for t in got["transitions"]]
    assert mechanisms and None not in mechanisms  # every transition identified, by a named mechanism
    assert got["observer"]["switch_events"] == ref["observer"]["switch_events"]


@needs_compiler
def test_monte_carlo_engines_agree(gain_file, tmp_path):
    """Four runs on two worker processes: the parent compiles the library once, the workers load it."""
    cache = Path(c_engine.cache_dir())
    summaries = {}
    for engine in ("numpy", "c"):
        result = _verify(gain_file, tmp_path / engine, "--scenario", "tip-out", "--monte-carlo", "4", "--workers", "2",
                         "--engine", engine)
        assert result.exit_code in (0, 1), result.output  # on perturbed plants: assumption not met, never an error
        summaries[engine] = _json(tmp_path / engine / "monte_carlo.json")
        assert summaries[engine]["engine"] == engine
        assert {r["engine"] for r in summaries[engine]["per_run"]} == {engine}
    libraries = list(cache.glob("*.so"))
    assert len(libraries) == 1  # compiled once (by the parent), not per worker
    ref, got = summaries["numpy"], summaries["c"]
    assert not got["failed_runs"] and got["runs"] == 4
    assert differences({k: v for k, v in ref.items() if k != "executor"},
                       {k: v for k, v in got.items() if k != "executor"}) == []
    worst = [_json(tmp_path / engine / "worst_run" / "verification.json") for engine in ("numpy", "c")]
    assert worst[1]["engine"] == "c" and differences(*worst) == []


@needs_compiler
def test_monte_carlo_on_a_dask_worker_process_loads_the_cached_library(tmp_path, monkeypatch):
    """A Dask worker in its own (spawned) process loads the library the parent compiled, unchanged."""
    distributed = pytest.importorskip("distributed", reason="the dask extra (dev installs it)")
    from concurrent.futures import ThreadPoolExecutor

    from hybridcert.certificates.verification.montecarlo import default_executor, monte_carlo
    from hybridcert.models.parameters import load_params

    monkeypatch.setenv("HYBRIDCERT_CACHE_DIR", str(tmp_path / "cache"))  # empty: the parent compiles
    doc, base, short = default_gain_document(), load_params(), {"duration_s": 1.5}
    built = c_engine.CObserverEngine(doc)  # the parent's build, as monte_carlo does it
    assert built.build.compiled
    stamp = built.build.library.stat().st_mtime_ns
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as lc:
        executor = default_executor(scheduler=lc.scheduler_address)
        try:
            dask = monte_carlo(doc, base, "tip-in", 2, seed=3, scenario_settings=short, executor=executor, engine="c")
        finally:
            executor.shutdown()
    with ThreadPoolExecutor(2) as pool:
        ref = monte_carlo(doc, base, "tip-in", 2, seed=3, scenario_settings=short, executor=pool)
    assert dask.engine == "c" and ref.engine == "numpy" and not dask.failed_runs
    assert [r["engine"] for r in dask.runs] == ["c", "c"]
    assert built.build.library.stat().st_mtime_ns == stamp and len(list(built.build.library.parent.glob("*.so"))) == 1
    for a, b in zip(ref.runs, dask.runs, strict=True):
        assert differences(a, b) == []  # but the engine


def test_verify_engine_c_without_compiler(gain_file, tmp_path, monkeypatch):
    monkeypatch.setenv("HYBRIDCERT_CC", "/nonexistent/cc")
    for extra in ((), ("--monte-carlo", "2")):
        out = tmp_path / f"out{len(extra)}"
        result = _verify(gain_file, out, "--scenario", "tip-out", "--engine", "c", *extra)
        assert result.exit_code == 2, result.output
        lines = result.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: --engine c: ") and "/nonexistent/cc" in lines[0]
        assert "Traceback" not in result.output and not out.exists()
    bad = _verify(gain_file, tmp_path / "bad", "--scenario", "tip-out", "--engine", "fortran")
    assert bad.exit_code == 2 and bad.stderr.startswith("error: --engine: unknown value 'fortran'")


def test_verify_engine_auto_without_compiler_runs_numpy(gain_file, tmp_path, monkeypatch):
    monkeypatch.setenv("HYBRIDCERT_CC", "/nonexistent/cc")
    result = _verify(gain_file, tmp_path / "auto", "--scenario", "tip-out", "--no-noise", "--duration-s", "1.5",
                     "--engine", "AUTO")
    assert result.exit_code == 0, result.output
    document = _json(tmp_path / "auto" / "verification.json")
    assert document["engine"] == "numpy" and "/nonexistent/cc" in document["engine_note"]
    assert "observer engine: numpy (the C engine is unavailable" in " ".join(result.stdout.split())
