"""``hybridcert replay`` over a fleet of logs (hybridcert.fleet): a glob or a folder of logs runs on the process
pool and on a Dask cluster with the same summary, row by row; a broken log is a failed row with its reason and the
others go on (exit code 1); each log's estimates file is the one-log replay of that log; names of logs with one
stem in two folders do not collide; bad input is one ``error:`` line, exit code 2 and nothing written."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.fleet import SUMMARY_COLUMNS, estimates_names, final_motor_inertia, fleet_logs, glob_base, log_summary
from hybridcert.models.parameters import load_params
from hybridcert.models.sensors import measure
from hybridcert.models.trajectory_io import write_measurements_csv
from hybridcert.observer.gainfile import read_gain_document
from hybridcert.observer.logs import (
    ESTIMATE_COLUMNS,
    mode_timeline,
    parquet_available,
    read_estimates,
    read_measurement_log,
)
from hybridcert.observer.runtime import HybridStateObserver
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import cached_simulation, default_gain_dict

runner = CliRunner()
N_LOGS = 22
"""Logs of the simulated fleet (plus two broken ones)."""
TRAVERSE_START_S = 3.05
"""The tip-out's traverse starts after this time (test_replay pins it): shorter logs have none..."""
TRAVERSE_OVER_S = 3.25
"""... and it is over (identified and left) before this time: longer logs have it whole."""


def _samples(k: int) -> int:
    """Samples of log k: 2500 to 4915 (the tip-out has 5001), so the first ones end before the traverse."""
    return 2500 + 115 * k


def _log_path(root: Path, k: int) -> Path:
    """Even logs in a/, odd ones in b/, named run_00, run_01, ... in each: one stem in two folders."""
    return root / "logs" / ("a" if k % 2 == 0 else "b") / f"run_{k // 2:02d}.csv"


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> dict:
    """A gain file and a folder of 22 measurement CSVs (one tip-out, different noise seeds and lengths), a log
    with a missing channel, one whose time goes backwards, and a file that is not a log."""
    root = tmp_path_factory.mktemp("fleet")
    gains = root / "gains.yaml"
    write_gain_file(gains, default_gain_dict())
    simulation = cached_simulation("default", "tip-out")
    sensors = load_params().sensors
    full = root / "full.csv"
    lengths = {}
    for k in range(N_LOGS):
        write_measurements_csv(full, measure(simulation, sensors, seed=100 + k))
        lines = full.read_text().splitlines()[: 1 + _samples(k)]
        path = _log_path(root, k)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(lines) + "\n")
        lengths[str(path)] = _samples(k)
    header, *rows = full.read_text().splitlines()[:2001]
    names = header.split(",")
    keep = [i for i, name in enumerate(names) if name != "p_FW_Pa"]
    no_brake = root / "logs" / "a" / "no_brake.csv"
    no_brake.write_text("\n".join(",".join(line.split(",")[i] for i in keep) for line in [header, *rows]) + "\n")
    rows[999], rows[1000] = rows[1000], rows[999]
    backwards = root / "logs" / "b" / "backwards.csv"
    backwards.write_text("\n".join([header, *rows]) + "\n")
    (root / "logs" / "README.txt").write_text("not a log\n")
    full.unlink()
    return {"root": root, "gains": gains, "lengths": lengths, "no_brake": no_brake, "backwards": backwards}


def _replay(gains: Path, log: str | Path, out: Path, *extra: str):
    return runner.invoke(cli.app, ["replay", str(gains), "--log", str(log), "-o", str(out), *extra])


def _summary(out: Path) -> dict:
    return json.loads((out / "fleet_summary.json").read_text())


def _csv_rows(out: Path) -> list[dict]:
    """fleet_summary.csv, its cells converted back as the JSON has them."""
    with (out / "fleet_summary.csv").open(newline="") as handle:
        reader = csv.DictReader(handle)
        assert tuple(reader.fieldnames or ()) == SUMMARY_COLUMNS
        rows = list(reader)
    ints = {"samples", "held_samples", "traverses", "identification_events"}
    texts = {"file", "status", "reason", "estimates", "engine"}
    out_rows = []
    for row in rows:
        converted = {}
        for name, cell in row.items():
            if cell == "" and name != "reason":
                converted[name] = None
            elif name in texts:
                converted[name] = cell
            else:
                converted[name] = int(cell) if name in ints else float(cell)
        out_rows.append(converted)
    return out_rows


@pytest.fixture(scope="module")
def pool_run(fleet, tmp_path_factory) -> dict:
    """The fleet by glob on the process pool (2 workers), estimates in the default format."""
    out = tmp_path_factory.mktemp("pool") / "out"
    result = _replay(fleet["gains"], f"{fleet['root']}/logs/**/*.csv", out, "--workers", "2")
    return {"out": out, "result": result}


def test_dask_cluster_and_process_pool_give_the_same_summary(fleet, pool_run, tmp_path):
    distributed = pytest.importorskip("distributed", reason="the dask extra (dev installs it)")
    pool = pool_run["result"]
    assert pool.exit_code == 1, pool.stderr  # two logs fail
    progress = [line for line in pool.stderr.splitlines() if line.startswith("replay: ")]
    assert 10 <= len(progress) <= 11 and progress[-1].startswith(f"replay: {N_LOGS + 2}/{N_LOGS + 2} logs (100 %)")

    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as lc:
        dask = _replay(fleet["gains"], fleet["root"] / "logs", out, "--scheduler", lc.scheduler_address,
                       "--estimates-format", "csv")  # a folder this time: the same logs, README.txt left out
    assert dask.exit_code == 1, dask.stderr
    pool_summary, dask_summary = _summary(pool_run["out"]), _summary(out)
    assert dask_summary["executor"] == f"dask at {lc.scheduler_address}"
    assert pool_summary["executor"] == "process pool (2 workers)"
    assert len(pool_summary["rows"]) == len(dask_summary["rows"]) == N_LOGS + 2
    for mine, theirs in zip(pool_summary["rows"], dask_summary["rows"], strict=True):
        theirs = dict(theirs)
        if theirs["estimates"] is not None:  # the one difference asked for: the format
            assert theirs["estimates"].endswith(".estimates.csv")
            theirs["estimates"] = theirs["estimates"].removesuffix(".csv") + (
                ".parquet" if parquet_available() else ".csv")
        assert mine == theirs, mine["file"]
    assert _csv_rows(out) == dask_summary["rows"]
    assert _csv_rows(pool_run["out"]) == pool_summary["rows"]
    for folder in (out, pool_run["out"]):
        assert not [p.name for p in folder.iterdir() if p.name.startswith(".")]  # no staged file left

    # the estimates files of the two runs (Parquet and CSV, or CSV twice) hold the same numbers
    for row in pool_summary["rows"]:
        if row["status"] == "ok":
            parquet, text = read_estimates(pool_run["out"] / row["estimates"]), read_estimates(
                out / (row["estimates"].rsplit(".estimates.", 1)[0] + ".estimates.csv"))
            for name in ESTIMATE_COLUMNS:
                assert_array_equal(parquet[name], text[name], err_msg=f"{row['file']}: {name}")


def test_broken_logs_fail_with_their_reason_and_the_others_are_replayed(fleet, pool_run):
    inertia = read_gain_document(fleet["gains"]).motor_inertia
    result = pool_run["result"]
    summary = _summary(pool_run["out"])
    rows = {row["file"]: row for row in summary["rows"]}
    assert summary["logs"] == N_LOGS + 2 and summary["ok"] == N_LOGS and summary["failed"] == 2

    no_brake, backwards = rows[str(fleet["no_brake"])], rows[str(fleet["backwards"])]
    assert no_brake["status"] == backwards["status"] == "failed"
    assert no_brake["reason"].startswith("missing column 'p_FW_Pa'")
    assert backwards["reason"].startswith("row 1001 (line 1002): t_s = 0.999 s goes backwards")
    assert all(no_brake[name] is None for name in SUMMARY_COLUMNS if name not in ("file", "status", "reason"))
    assert f"FAILED {fleet['backwards']}: row 1001" in result.stdout
    assert f"{N_LOGS + 2} logs, {N_LOGS} ok, 2 failed" in result.stdout

    assert set(rows) - {str(fleet["no_brake"]), str(fleet["backwards"])} == set(fleet["lengths"])
    for path, n in fleet["lengths"].items():
        row = rows[path]
        assert row["status"] == "ok" and row["reason"] == "" and row["engine"] == "numpy", row
        t = np.loadtxt(path, delimiter=",", skiprows=1, usecols=[0])
        assert row["samples"] == n and row["duration_s"] == float(t[-1] - t[0])
        assert row["held_samples"] == 0
        assert sum(row[f"time_{mode}_s"] for mode in ("negative_contact", "traverse", "positive_contact")) == \
            pytest.approx(row["duration_s"], abs=1e-9)
        if t[-1] < TRAVERSE_START_S:  # ends before the tip-out's traverse: in contact throughout
            assert row["traverses"] == 0 and row["traverse_median_s"] is None and row["identification_events"] == 0
            assert row["time_positive_contact_s"] == row["duration_s"]
        elif t[-1] > TRAVERSE_OVER_S:
            assert row["traverses"] >= 1 and row["identification_events"] >= 2
            assert 0.02 < row["traverse_min_s"] <= row["traverse_median_s"] <= row["traverse_max_s"] < 0.1
        assert 100 < row["peak_abs_T_hs_hat_N_m"] < 2000
        if row["traverses"] == 0:  # no fit yet: the estimators run the gain file's inertia
            assert row["J_m_hat_final_kg_m2"] == inertia.nominal_kg_m2
        elif t[-1] > TRAVERSE_OVER_S:  # the traverse's fit moved it, within the box
            assert row["J_m_hat_final_kg_m2"] != inertia.nominal_kg_m2
            assert inertia.lower_kg_m2 <= row["J_m_hat_final_kg_m2"] <= inertia.upper_kg_m2
    assert any(row["traverses"] == 0 for row in rows.values() if row["status"] == "ok")
    assert sum(row["status"] == "ok" and row["traverses"] >= 1 for row in rows.values()) >= N_LOGS // 2


def test_each_estimates_file_is_the_one_log_replay(fleet, pool_run, tmp_path):
    summary = _summary(pool_run["out"])
    names = [row["estimates"] for row in summary["rows"] if row["status"] == "ok"]
    assert len(set(names)) == N_LOGS  # a/run_00 and b/run_00 do not collide
    suffix = ".parquet" if parquet_available() else ".csv"
    assert f"a__run_00.estimates{suffix}" in names and f"b__run_00.estimates{suffix}" in names
    assert sorted(p.name for p in pool_run["out"].iterdir()) == sorted([*names, "fleet_summary.csv",
                                                                         "fleet_summary.json"])

    k = N_LOGS - 3  # a long log, with the traverse
    log = _log_path(fleet["root"], k)
    single = _replay(fleet["gains"], log, tmp_path / "single")
    assert single.exit_code == 0, single.stderr
    assert sorted(p.name for p in (tmp_path / "single").iterdir()) == ["estimates.csv"]  # one log: as before
    alone = read_estimates(tmp_path / "single" / "estimates.csv")
    row = next(r for r in summary["rows"] if r["file"] == str(log))
    in_fleet = read_estimates(pool_run["out"] / row["estimates"])
    for name in ESTIMATE_COLUMNS:
        assert_array_equal(in_fleet[name], alone[name], err_msg=name)

    # the row's numbers, from the one-log replay's estimates
    stays = mode_timeline(alone["t_s"], alone["mode_hat"])
    traverses = [end - start for start, end, mode in stays if mode == "traverse"]
    assert row["traverses"] == len(traverses) >= 1 and row["identification_events"] == len(stays) - 1
    assert row["traverse_median_s"] == float(np.median(traverses))
    assert row["peak_abs_T_hs_hat_N_m"] == float(np.max(np.abs(alone["T_hs_hat_N_m"])))
    assert row["time_traverse_s"] == pytest.approx(sum(traverses), abs=1e-12)
    observer = HybridStateObserver.from_gain_file(fleet["gains"])
    direct = observer.run(read_measurement_log(log, read_gain_document(fleet["gains"]).sample_time_s).columns)
    assert row["J_m_hat_final_kg_m2"] == float(direct["J_m_hat_kg_m2"][-1]) == float(alone["J_m_hat_kg_m2"][-1])


def test_final_motor_inertia_is_none_without_one():
    """A gain file that identifies no inertia (J_m^ nan throughout) and an empty log: None, which the JSON writes
    as null (it allows no nan)."""
    assert final_motor_inertia(np.full(4, np.nan)) is None and final_motor_inertia(np.empty(0)) is None
    assert final_motor_inertia(np.array([0.05, 0.05, 0.0512])) == 0.0512
    n = 4
    estimates = {"t_s": np.arange(n) * 1e-3, "mode_hat": np.array(["positive_contact"] * n, dtype=object),
                 "T_hs_hat_N_m": np.ones(n), "held": np.zeros(n, dtype=bool), "J_m_hat_kg_m2": np.full(n, np.nan)}
    row = log_summary(Path("run.csv"), estimates, "numpy", "run.estimates.csv")
    assert row["J_m_hat_final_kg_m2"] is None and tuple(row) == SUMMARY_COLUMNS
    json.dumps(row, allow_nan=False)


def test_fleet_on_the_c_engine_builds_it_once_in_the_parent(fleet, pool_run, tmp_path, monkeypatch):
    from hybridcert.observer.c_engine import unavailable_reason

    if unavailable_reason() is not None:
        pytest.skip(f"no C engine here: {unavailable_reason()}")
    cache = tmp_path / "cache"
    monkeypatch.setenv("HYBRIDCERT_CACHE_DIR", str(cache))
    out = tmp_path / "c"
    result = _replay(fleet["gains"], f"{fleet['root']}/logs/a/*.csv", out, "--engine", "c", "--workers", "2")
    assert result.exit_code == 1, result.stderr  # a/no_brake.csv
    rows = [row for row in _summary(out)["rows"] if row["status"] == "ok"]
    assert len(rows) == N_LOGS // 2
    assert {row["engine"] for row in rows} == {"C (cached library)"}  # compiled before the workers started
    assert len(list((cache / "observer").glob("*.so"))) == 1
    numpy_rows = {row["file"]: row for row in _summary(pool_run["out"])["rows"]}
    for row in rows:
        ref = numpy_rows[row["file"]]
        for name in ("samples", "held_samples", "traverses", "identification_events"):
            assert row[name] == ref[name], (row["file"], name)
        assert row["peak_abs_T_hs_hat_N_m"] == pytest.approx(ref["peak_abs_T_hs_hat_N_m"], rel=1e-9)
        assert row["J_m_hat_final_kg_m2"] == pytest.approx(ref["J_m_hat_final_kg_m2"], rel=1e-12)


def test_bad_fleet_input_is_one_error_line_and_writes_nothing(fleet, tmp_path):
    out = tmp_path / "out"
    cases = [
        ((f"{fleet['root']}/logs/**/*.MF4",), "no file matches the pattern"),
        ((tmp_path,), "the folder holds no log file"),
        ((fleet["root"] / "logs", "--workers", "0"), "--workers must be an integer >= 1 (got 0)"),
        ((fleet["root"] / "logs", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"), "--workers applies to"),
        ((fleet["root"] / "logs", "--estimates-format", "xlsx"), "--estimates-format: unknown value 'xlsx'"),
        ((fleet["root"] / "logs", "--resample", "cubic"), "--resample: unknown value 'cubic'"),
        ((fleet["root"] / "logs", "--engine", "fortran"), "--engine: unknown value 'fortran'"),
    ]
    for (log, *extra), message in cases:
        result = _replay(fleet["gains"], log, out, *extra)
        assert result.exit_code == 2, (message, result.stdout, result.stderr)
        lines = result.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], (message, lines)
        assert "Traceback" not in result.stderr and not out.exists()
    bad_gains = tmp_path / "gains.yaml"
    bad_gains.write_text("not: a gain file\n")
    result = _replay(bad_gains, fleet["root"] / "logs", out)
    assert result.exit_code == 2 and result.stderr.startswith("error: ") and not out.exists()


def test_log_resolution_and_names(tmp_path):
    (tmp_path / "logs" / "x").mkdir(parents=True)
    for name in ("logs/run.csv", "logs/run.MF4", "logs/x/run.csv", "logs/x/.hidden.csv", "logs/x/a__b.csv",
                 "logs/x__a/b.csv", "logs/notes.txt"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("")
    base, logs = fleet_logs(str(tmp_path / "logs"), exclude=tmp_path / "logs" / "x__a")
    assert base == tmp_path / "logs"
    assert [p.relative_to(base).as_posix() for p in logs] == ["run.MF4", "run.csv", "x/a__b.csv", "x/run.csv"]
    assert estimates_names(logs, base, "csv") == ["run.MF4.estimates.csv", "run.csv.estimates.csv",
                                                  "x__a__b.estimates.csv", "x__run.estimates.csv"]
    base, logs = fleet_logs(str(tmp_path / "logs" / "**" / "*.csv"))
    assert base == tmp_path / "logs" and len(logs) == 4  # the hidden file left out
    assert estimates_names(logs, base, "parquet") == ["run.estimates.parquet", "x__a__b.csv~1.estimates.parquet",
                                                      "x__run.estimates.parquet", "x__a__b.csv~2.estimates.parquet"]
    assert glob_base("logs/2024/*/run?.csv") == Path("logs/2024") and glob_base("*.csv") == Path(".")
    assert fleet_logs(str(tmp_path / "logs" / "run.csv")) is None  # one file: the one-log replay
    assert fleet_logs(str(tmp_path / "missing.csv")) is None  # its replay says it is not there
