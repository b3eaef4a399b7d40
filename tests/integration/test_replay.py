"""``hybridcert replay`` and the observer's CSV edge (observer.logs): the replay of a simulated tip-out is the
observer's own output bit for bit, missing samples are held and flagged, every bad input is one ``error:`` line with
exit code 2 and no output file, and the replay path never imports CasADi or cvxpy."""

from __future__ import annotations

import csv
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.cmd_replay import TRUTH_COLUMNS, unknown_truth
from hybridcert.models.parameters import load_params
from hybridcert.models.sensors import MEASUREMENT_COLUMNS, measure
from hybridcert.models.trajectory_io import write_measurements_csv
from hybridcert.observer import logs as logs_module
from hybridcert.observer.logs import (
    ESTIMATE_COLUMNS,
    LOG_COLUMNS,
    LogError,
    _parse_careful,
    mode_timeline,
    parquet_available,
    read_estimates,
    read_estimates_csv,
    read_measurement_log,
    write_estimates,
    write_estimates_csv,
)
from hybridcert.observer.runtime import HybridStateObserver
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import cached_simulation, default_gain_dict

runner = CliRunner()
SAMPLE_TIME_S = 1e-3


def _gain_document() -> dict:
    return default_gain_dict()


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """A gain file and the measurements.csv of a simulated, noisy tip-out (5 s at 1 kHz)."""
    folder = tmp_path_factory.mktemp("replay")
    gains = folder / "gains.yaml"
    write_gain_file(gains, _gain_document())
    log = folder / "measurements.csv"
    write_measurements_csv(log, measure(cached_simulation("default", "tip-out"), load_params().sensors, seed=3))
    return {"gains": gains, "log": log}


def _read_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    return rows[0], rows[1:]


def _columns_by_csv_module(path: Path) -> dict[str, np.ndarray]:
    """The log's columns, parsed independently of observer.logs (csv module and float)."""
    header, rows = _read_rows(path)
    return {name: np.array([float(r[header.index(name)]) if r[header.index(name)].strip() else np.nan for r in rows])
            for name in LOG_COLUMNS}


def _write_log(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    path.write_text("\n".join(",".join(r) for r in [header, *rows]) + "\n")
    return path


def _replay(gains: Path, log: Path, out: Path, *extra: str):
    return runner.invoke(cli.app, ["replay", str(gains), "--log", str(log), "--out", str(out), *extra])


def _direct_run(gains: Path, columns: dict[str, np.ndarray], mode: str | None = None) -> dict[str, np.ndarray]:
    """The observer's run, with the truth columns a replay writes (unknown: nan)."""
    observer = HybridStateObserver.from_gain_file(gains)
    observer.reset(mode=mode)
    out = observer.run(columns)
    return {**out, **unknown_truth(len(out["t_s"]))}


def _assert_same_estimates(written: dict[str, np.ndarray], direct: dict[str, np.ndarray]) -> None:
    for name in ESTIMATE_COLUMNS:
        if name in TRUTH_COLUMNS:  # a replay has no truth
            assert np.all(np.isnan(np.asarray(written[name], dtype=float))), name
        elif name == "mode_hat":
            assert written[name].tolist() == [str(m) for m in direct[name]]
        else:
            assert_array_equal(written[name], np.asarray(direct[name], dtype=written[name].dtype), err_msg=name)


# ---------------------------------------------------------------------------------------------------------------
# replay = the observer, bit for bit


def test_log_columns_are_the_simulators():
    assert LOG_COLUMNS == MEASUREMENT_COLUMNS


def test_replay_of_tip_out_equals_direct_run(files, tmp_path):
    out = tmp_path / "out"
    result = _replay(files["gains"], files["log"], out)
    assert result.exit_code == 0, result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["estimates.csv"]  # no temporaries left
    header, rows = _read_rows(out / "estimates.csv")
    assert tuple(header) == ESTIMATE_COLUMNS
    assert len(rows) == 5001

    direct = _direct_run(files["gains"], _columns_by_csv_module(files["log"]))
    written = {name: [r[i] for r in rows] for i, name in enumerate(header)}  # the file, by the csv module
    assert written["mode_hat"] == [str(m) for m in direct["mode_hat"]]
    assert written["held"] == ["0"] * 5001
    for name in ("t_s", "T_hs_hat_N_m", "theta_b_hat_rad", "residual_contact", "residual_traverse"):
        assert_array_equal(np.array([float(v) for v in written[name]]), direct[name], err_msg=name)
    _assert_same_estimates(read_estimates_csv(out / "estimates.csv"), direct)

    stays = mode_timeline(direct["t_s"], direct["mode_hat"])
    assert [mode for _, _, mode in stays] == ["positive_contact", "traverse", "negative_contact"]
    assert 3.05 < stays[1][0] < 3.12 and 0.02 < stays[1][1] - stays[1][0] < 0.1  # the paper's traverse, roughly
    assert "5001 samples" in result.stdout and "0 held" in result.stdout and "samples/s" in result.stdout
    assert "traverse" in result.stdout and "estimated mode timeline" in result.stdout


def test_replayed_motor_inertia_is_the_runtimes(files, tmp_path):
    """The estimates file's J_m_hat_kg_m2 is the runtime's run() output (numpy): the gain file's nominal inertia
    until the tip-out's traverse, then the fit's, bit for bit in the CSV and in Parquet."""
    from hybridcert.observer.gainfile import read_gain_document

    direct = _direct_run(files["gains"], _columns_by_csv_module(files["log"]))["J_m_hat_kg_m2"]
    inertia = read_gain_document(files["gains"]).motor_inertia
    assert np.all(np.isfinite(direct)) and direct[0] == inertia.nominal_kg_m2 != direct[-1]
    formats = ("csv", "parquet") if parquet_available() else ("csv",)
    for fmt in formats:
        out = tmp_path / fmt
        result = _replay(files["gains"], files["log"], out, "--estimates-format", fmt)
        assert result.exit_code == 0, result.stderr
        written = read_estimates(out / f"estimates.{fmt}")["J_m_hat_kg_m2"]
        assert_array_equal(written, direct, err_msg=fmt)
    header, rows = _read_rows(tmp_path / "csv" / "estimates.csv")
    i = header.index("J_m_hat_kg_m2")
    assert header[i - 1] == "T_hs_std_N_m"  # after the band and its std
    assert_array_equal(np.array([float(r[i]) for r in rows]), direct)


def test_mode_init_starts_the_observer_there(files, tmp_path):
    result = _replay(files["gains"], files["log"], tmp_path / "out", "--mode-init", "traverse")
    assert result.exit_code == 0, result.stderr
    direct = _direct_run(files["gains"], _columns_by_csv_module(files["log"]), mode="traverse")
    assert direct["mode_hat"][0] == "traverse"
    _assert_same_estimates(read_estimates_csv(tmp_path / "out" / "estimates.csv"), direct)


def test_fast_and_careful_parsers_agree(files, tmp_path):
    """np.loadtxt (the fast path) and the csv module give the same doubles; extra columns, any order, CRLF, BOM."""
    fast = read_measurement_log(files["log"], SAMPLE_TIME_S)
    assert fast.n_samples == 5001 and fast.max_step_deviation < 1e-6
    header, rows = _read_rows(files["log"])
    body = "\n".join(",".join(r) for r in rows)
    data, lines = _parse_careful(files["log"], body, header, list(range(len(header))))
    assert_array_equal(lines, np.arange(2, 5003))
    for j, name in enumerate(header):
        assert_array_equal(fast.columns[name], data[:, j], err_msg=name)

    order = [5, 0, 3, 1, 4, 2]
    shuffled = [["mode", *(header[i] for i in order), "note"]]
    shuffled += [["traverse", *(r[i] for i in order), '"a, quoted note"' if k == 7 else "x"]
                 for k, r in enumerate(rows)]
    crlf = tmp_path / "shuffled.csv"
    crlf.write_bytes(("\ufeff" + "\r\n".join(",".join(r) for r in shuffled) + "\r\n").encode("utf-8"))
    careful = read_measurement_log(crlf, SAMPLE_TIME_S)  # the quoted cell sends it through the csv module
    for name in LOG_COLUMNS:
        assert_array_equal(careful.columns[name], fast.columns[name], err_msg=name)
    unquoted = tmp_path / "unquoted.csv"  # the fast path, with further columns skipped
    unquoted.write_bytes(crlf.read_bytes().replace(b'"a, quoted note"', b"note"))
    for name in LOG_COLUMNS:
        assert_array_equal(read_measurement_log(unquoted, SAMPLE_TIME_S).columns[name], fast.columns[name])


def test_estimates_file_round_trips_exactly(tmp_path):
    rng = np.random.default_rng(np.random.SeedSequence(7))
    n = 50
    estimates = {
        "t_s": np.arange(n) * 1e-3, "mode_hat": np.array(["traverse", "negative_contact"] * 25, dtype=object),
        "T_hs_hat_N_m": rng.normal(size=n) * 300, "theta_b_hat_rad": rng.uniform(-0.02, 0.02, n),
        "residual_contact": rng.exponential(size=n), "residual_traverse": rng.exponential(size=n) * 1e-9,
        "held": rng.random(n) < 0.3, **unknown_truth(n),
    }
    estimates.update({name: rng.normal(size=n) for name in ESTIMATE_COLUMNS if name not in estimates})
    write_estimates_csv(tmp_path / "e.csv", estimates)
    back = read_estimates_csv(tmp_path / "e.csv")
    _assert_same_estimates(back, estimates)
    assert back["held"].dtype == bool
    assert [p.name for p in tmp_path.iterdir()] == ["e.csv"]


# ---------------------------------------------------------------------------------------------------------------
# pyarrow: Parquet estimates, the faster CSV writer and reader, the same numbers without it

needs_pyarrow = pytest.mark.skipif(not parquet_available(), reason="pyarrow is not installed (the parquet extra)")


@pytest.fixture
def no_pyarrow(monkeypatch):
    """The observer's log edge as on a machine without pyarrow."""
    monkeypatch.setattr(logs_module, "pyarrow_modules", lambda: None)


def _estimates_with_specials(n: int = 200) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(np.random.SeedSequence(11))
    special = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 1e16, 1e15, 1e-5, 1e-4, 5e-324, 0.1, 1.0, 2.0 ** 60,
                        1.7976931348623157e308, 2.5e-7, -123456.789])
    estimates = {
        "t_s": np.arange(n) * 1e-3, "mode_hat": np.array(["traverse", "negative_contact", "positive_contact"] * n,
                                                         dtype=object)[:n],
        "T_hs_hat_N_m": special[rng.integers(0, special.size, n)], "theta_b_hat_rad": rng.standard_normal(n),
        "residual_contact": rng.exponential(size=n), "residual_traverse": rng.exponential(size=n) * 1e-9,
        "held": rng.random(n) < 0.3, **unknown_truth(n),
    }
    return {**estimates, **{name: rng.exponential(size=n) for name in ESTIMATE_COLUMNS if name not in estimates}}


@needs_pyarrow
def test_parquet_and_both_csv_writers_read_back_bit_for_bit(tmp_path, monkeypatch):
    estimates = _estimates_with_specials()
    write_estimates(tmp_path / "e.parquet", estimates, "parquet")
    write_estimates_csv(tmp_path / "arrow.csv", estimates)
    with monkeypatch.context() as patch:
        patch.setattr(logs_module, "pyarrow_modules", lambda: None)
        write_estimates_csv(tmp_path / "repr.csv", estimates)
        with pytest.raises(LogError, match="needs pyarrow"):
            read_estimates(tmp_path / "e.parquet")
    assert (tmp_path / "e.parquet").read_bytes()[:4] == b"PAR1"
    for name in ("e.parquet", "arrow.csv", "repr.csv"):
        back = read_estimates(tmp_path / name)
        _assert_same_estimates(back, estimates)
        assert back["held"].dtype == bool and back["mode_hat"].dtype.kind == "U", name
        assert_array_equal(back["T_hs_hat_N_m"].view(np.int64), estimates["T_hs_hat_N_m"].view(np.int64))  # -0.0
    header_a, rows_a = _read_rows(tmp_path / "arrow.csv")
    header_r, rows_r = _read_rows(tmp_path / "repr.csv")
    assert header_a == header_r == list(ESTIMATE_COLUMNS) and len(rows_a) == len(rows_r) == 200
    for row_a, row_r in zip(rows_a, rows_r, strict=True):  # the text of a float may differ, its value does not
        for name, a, r in zip(header_a, row_a, row_r, strict=True):
            if name == "mode_hat":
                assert a == r
            else:
                assert np.float64(a).view(np.int64) == np.float64(r).view(np.int64) or (a == r == "nan"), (name, a, r)
    assert all(r[header_r.index("held")] in ("0", "1") for r in rows_a)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrow.csv", "e.parquet", "repr.csv"]


def test_label_codes_of_object_and_string_arrays():
    """The Parquet writer's dictionary: by the label objects' addresses for an observer's object array, by value
    for a numpy string array, by a dict past FEW_LABELS distinct objects; always labels[codes] == the texts."""
    rng = np.random.default_rng(5)
    labels = np.array(["negative_contact", "traverse", "positive_contact"], dtype=object)
    observed = labels[rng.integers(0, 3, 5000)]
    same_text = np.array(["".join(["trav", "erse"]) for _ in range(3 * logs_module.FEW_LABELS)] + ["traverse"],
                         dtype=object)  # distinct objects, one text
    many = np.array([f"m{k % 500}" for k in range(2000)], dtype=object)
    for values in (observed, observed.astype(str), observed[::3], same_text, many, np.array([], dtype=object)):
        codes, found = logs_module.label_codes(values)
        assert codes.dtype == np.int32 and len(set(found)) == len(found)
        assert [found[c] for c in codes] == [str(v) for v in values]
    assert logs_module.label_codes(observed)[1] == [str(v) for v in dict.fromkeys(observed.tolist())]
    assert logs_module.label_codes(same_text)[1] == ["traverse"] and len(logs_module.label_codes(many)[1]) == 500


@needs_pyarrow
def test_replay_writes_parquet_on_request(files, tmp_path):
    result = _replay(files["gains"], files["log"], tmp_path / "out", "--estimates-format", "parquet")
    assert result.exit_code == 0, result.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["estimates.parquet"]
    assert "wrote " + str(tmp_path / "out" / "estimates.parquet") in " ".join(result.stdout.split())
    direct = _direct_run(files["gains"], _columns_by_csv_module(files["log"]))
    _assert_same_estimates(read_estimates_csv(tmp_path / "out" / "estimates.parquet"), direct)
    auto = _replay(files["gains"], files["log"], tmp_path / "auto", "--estimates-format", "auto")
    assert auto.exit_code == 0 and sorted(p.name for p in (tmp_path / "auto").iterdir()) == ["estimates.parquet"]


def test_parquet_without_pyarrow_is_one_error_line(files, tmp_path, no_pyarrow):
    out = tmp_path / "out"
    _assert_one_error_line(_replay(files["gains"], files["log"], out, "--estimates-format", "parquet"), out,
                           "--estimates-format parquet needs pyarrow")
    result = _replay(files["gains"], files["log"], out, "--estimates-format", "auto")  # auto: CSV, then
    assert result.exit_code == 0 and sorted(p.name for p in out.iterdir()) == ["estimates.csv"]
    _assert_same_estimates(read_estimates(out / "estimates.csv"),
                           _direct_run(files["gains"], _columns_by_csv_module(files["log"])))


@needs_pyarrow
def test_the_pyarrow_reader_gives_the_numbers_and_errors_of_np_loadtxt(files, tmp_path, monkeypatch):
    header, rows = _read_rows(files["log"])
    for k in range(100, 120):
        rows[k][header.index("T_m_N_m")] = ["", "nan", "NaN", " 12.5", "+1e3 ", "-inf"][k % 6]
    variants = {
        "odd cells": _write_log(tmp_path / "odd.csv", header, rows),
        "extra columns, CRLF, BOM": tmp_path / "crlf.csv",
        "plain": files["log"],
    }
    extra = [["note", *header, "mode"], *[["x", *r, "traverse"] for r in rows[:2000]]]
    variants["extra columns, CRLF, BOM"].write_bytes(("\ufeff" + "\r\n".join(",".join(r) for r in extra) + "\r\n\n")
                                                     .encode("utf-8"))
    for path in variants.values():  # each of these is read by pyarrow...
        raw = path.read_bytes()
        names = raw[:raw.index(b"\n")].decode("utf-8-sig").strip().split(",")
        assert logs_module._parse_arrow(raw, raw.index(b"\n") + 1, len(names),
                                        [names.index(c) for c in LOG_COLUMNS]) is not None, path
    rows[130][header.index("omega_w_rad_s")] = "  "  # ... this one not (whitespace only: the csv module reads it)
    variants["whitespace cell"] = _write_log(tmp_path / "blank.csv", header, rows)
    bad = [r[:] for r in rows]
    bad[1500][header.index("p_FW_Pa")] = "1.2.3"
    bad_log = _write_log(tmp_path / "bad.csv", header, bad)
    for what, path in variants.items():
        fast = read_measurement_log(path, SAMPLE_TIME_S)
        with monkeypatch.context() as patch:
            patch.setattr(logs_module, "pyarrow_modules", lambda: None)
            plain = read_measurement_log(path, SAMPLE_TIME_S)
        for name in LOG_COLUMNS:
            assert_array_equal(fast.columns[name].view(np.int64), plain.columns[name].view(np.int64),
                               err_msg=f"{what}: {name}")
    assert read_measurement_log(variants["plain"], SAMPLE_TIME_S).columns["T_m_N_m"].flags.c_contiguous
    errors = []
    for patched in (False, True):
        with monkeypatch.context() as patch:
            if patched:
                patch.setattr(logs_module, "pyarrow_modules", lambda: None)
            with pytest.raises(LogError) as err:
                read_measurement_log(bad_log, SAMPLE_TIME_S)
            errors.append(str(err.value))
    assert errors[0] == errors[1] and "row 1501 (line 1502), column 'p_FW_Pa': '1.2.3' is not a number" in errors[0]


# ---------------------------------------------------------------------------------------------------------------
# missing samples


def test_missing_samples_are_held_flagged_and_recovered(files, tmp_path):
    header, rows = _read_rows(files["log"])
    blanks = {"omega_m_rad_s": range(2000, 2050), "T_m_N_m": range(2100, 2110), "p_FW_Pa": range(3200, 3201)}
    for name, rows_blank in blanks.items():
        for k in rows_blank:
            rows[k][header.index(name)] = "" if k % 2 else "nan"  # an empty cell or a written NaN
    rows[3600][header.index("omega_w_rad_s")] = "  "  # whitespace only: also a missing sample
    gapped_log = _write_log(tmp_path / "gapped.csv", header, rows)
    held_rows = sorted({k for r in blanks.values() for k in r} | {3600})

    result = _replay(files["gains"], gapped_log, tmp_path / "out")
    assert result.exit_code == 0, result.stderr
    assert f"{len(held_rows)} held" in result.stdout
    gapped = read_estimates_csv(tmp_path / "out" / "estimates.csv")
    assert_array_equal(np.flatnonzero(gapped["held"]), held_rows)
    _assert_same_estimates(gapped, _direct_run(files["gains"], _columns_by_csv_module(gapped_log)))

    clean = _direct_run(files["gains"], _columns_by_csv_module(files["log"]))
    assert np.all(np.isfinite(gapped["T_hs_hat_N_m"]))
    assert_array_equal(gapped["T_hs_hat_N_m"][:2001], clean["T_hs_hat_N_m"][:2001])  # identical up to the gap
    assert gapped["mode_hat"].tolist() == [str(m) for m in clean["mode_hat"]]  # same mode sequence throughout
    peak = np.max(np.abs(clean["T_hs_hat_N_m"]))
    recovered = np.r_[2300:3200, 3400:3600, 3800:5001]  # 200 samples after each gap
    assert np.max(np.abs(gapped["T_hs_hat_N_m"][recovered] - clean["T_hs_hat_N_m"][recovered])) < 1e-6 * peak


# ---------------------------------------------------------------------------------------------------------------
# bad input: one line, exit 2, no output


def _bad_logs(folder: Path, header: list[str], rows: list[list[str]]) -> dict[str, tuple[Path, list[str]]]:
    """name: (log file, fragments the error line must contain)."""

    def variant(name: str, edit) -> Path:
        h, r = list(header), [list(row) for row in rows[:400]]
        edit(h, r)
        return _write_log(folder / f"{name}.csv", h, r)

    it = header.index("t_s")
    i_w, i_m = header.index("omega_w_rad_s"), header.index("T_m_N_m")

    def drop_column(h, r):
        del h[i_w]
        for row in r:
            del row[i_w]

    def backwards(h, r):
        r[100][it] = "0.0985"

    def repeated(h, r):
        r[100][it] = r[99][it]

    def slow_clock(h, r):
        for k, row in enumerate(r):
            row[it] = repr(2e-3 * k)

    def non_numeric(h, r):
        r[10][i_m] = "abc"

    def no_time(h, r):
        r[50][it] = ""

    def short_row(h, r):
        del r[20][-1]

    return {
        "missing column": (variant("missing_column", drop_column), ["missing_column.csv", "'omega_w_rad_s'"]),
        "time backwards": (variant("backwards", backwards), ["row 101 (line 102)", "backwards", "t_s"]),
        "time repeated": (variant("repeated", repeated), ["row 101 (line 102)", "repeats"]),
        "wrong sample time": (variant("slow_clock", slow_clock), ["time step 0.002 s", "sample time 0.001 s"]),
        "non-numeric": (variant("non_numeric", non_numeric), ["row 11 (line 12)", "'T_m_N_m'", "'abc'"]),
        "missing time": (variant("no_time", no_time), ["row 51 (line 52)", "t_s"]),
        "short row": (variant("short_row", short_row), ["row 21 (line 22)", "5 fields", "header 6"]),
        "only a header": (_write_log(folder / "header_only.csv", header, []), ["header_only.csv", "no samples"]),
        "missing log": (folder / "nope.csv", ["nope.csv", "not found"]),
    }


def _assert_one_error_line(result, out: Path, *fragments: str) -> None:
    assert result.exit_code == 2, (result.exit_code, result.stdout, result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert "Traceback" not in result.stderr + result.stdout and result.stdout == ""
    assert not (out / "estimates.csv").exists() and not out.exists()


BAD_LOGS = ["missing column", "time backwards", "time repeated", "wrong sample time", "non-numeric", "missing time",
            "short row", "only a header", "missing log"]


@pytest.mark.parametrize("case", BAD_LOGS)
def test_bad_log_is_one_error_line(files, tmp_path, case):
    header, rows = _read_rows(files["log"])
    log, fragments = _bad_logs(tmp_path, header, rows)[case]
    out = tmp_path / "out"
    _assert_one_error_line(_replay(files["gains"], log, out), out, *fragments)
    with pytest.raises(LogError):
        read_measurement_log(log, SAMPLE_TIME_S)


def test_bad_gain_file_mode_and_options(files, tmp_path):
    out = tmp_path / "out"
    _assert_one_error_line(_replay(tmp_path / "missing.yaml", files["log"], out), out, "missing.yaml", "not found")
    broken = tmp_path / "broken.yaml"
    broken.write_text("schema_version: 1\n")
    _assert_one_error_line(_replay(broken, files["log"], out), out, "broken.yaml")
    no_clock = tmp_path / "no_clock.yaml"
    no_clock.write_text(re.sub(r"(?m)^sample_time_s: .*$", "sample_time_s: 0.0", files["gains"].read_text()))
    _assert_one_error_line(_replay(no_clock, files["log"], out), out, "no_clock.yaml", "sample_time_s")
    _assert_one_error_line(_replay(files["gains"], files["log"], out, "--mode-init", "q4"), out, "--mode-init", "q4")
    _assert_one_error_line(_replay(files["gains"], files["log"], out, "--step-rtol", "-1"), out, "--step-rtol")
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    result = _replay(files["gains"], files["log"], a_file)
    assert result.exit_code == 2 and result.stderr.startswith("error: ") and "--out must be a folder" in result.stderr
    assert a_file.read_text() == ""


def test_step_tolerance_is_a_named_argument(files, tmp_path):
    header, rows = _read_rows(files["log"])
    it = header.index("t_s")
    for k, row in enumerate(rows):
        row[it] = repr(k * 1e-3 + (2e-5 if k % 2 else 0.0))  # +-2 % jitter
    jittery = _write_log(tmp_path / "jitter.csv", header, rows)
    with pytest.raises(LogError, match=r"relative tolerance 0\.01"):
        read_measurement_log(jittery, SAMPLE_TIME_S)
    log = read_measurement_log(jittery, SAMPLE_TIME_S, step_rtol=0.05)
    assert log.step_rtol == 0.05 and 0.019 < log.max_step_deviation < 0.021
    result = _replay(files["gains"], jittery, tmp_path / "out", "--step-rtol", "0.05")
    assert result.exit_code == 0, result.stderr


# ---------------------------------------------------------------------------------------------------------------
# imports


def test_replay_path_imports_neither_casadi_nor_cvxpy(files, tmp_path):
    out = tmp_path / "out"
    code = (
        "import sys\n"
        "import hybridcert.observer.logs\n"
        "ours = sorted(m for m in sys.modules\n"
        "              if m.split('.')[:2] in (['hybridcert', p] for p in ('models', 'synthesis', 'certificates')))\n"
        "print('logs imports:', ours)\n"
        "from hybridcert.cli import app\n"
        "try:\n"
        f"    app(['replay', {str(files['gains'])!r}, '--log', {str(files['log'])!r}, '--out', {str(out)!r}])\n"
        "except SystemExit as stop:\n"
        "    assert not stop.code, stop.code\n"
        "print('heavy:', [m for m in ('casadi', 'cvxpy', 'pandas') if m in sys.modules])\n"
    )  # pandas: pyarrow, when installed, is used through buffers, not its conversions that import pandas
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "logs imports: []" in done.stdout
    assert "heavy: []" in done.stdout
    assert (out / "estimates.csv").exists()


def test_mode_timeline():
    t = np.arange(6) * 0.5
    mode = np.array(["a", "a", "b", "b", "b", "a"], dtype=object)
    assert mode_timeline(t, mode) == [(0.0, 1.0, "a"), (1.0, 2.5, "b"), (2.5, 2.5, "a")]
    assert mode_timeline(np.zeros(0), np.zeros(0, dtype=object)) == []


# ---------------------------------------------------------------------------------------------------------------
# a CSV log as another tool writes it: other column names and units, ';' separators and ',' decimals, 2 ms, time in ms

RPM = 2 * math.pi / 60
FOREIGN = {  # observer signal: (column, factor from SI to the column's unit, unit)
    "T_m_ref_N_m": ("MotMomSoll", 1.0, "N m"),
    "T_m_N_m": ("MotMom", 1.0, "N m"),
    "omega_m_rad_s": ("MotDrehzahl", 1 / RPM, "rpm"),
    "omega_w_rad_s": ("RadDrehzahl", 1.0, "rad/s"),
    "p_FW_Pa": ("Bremsdruck", 1e-5, "bar"),
}
FOREIGN_MAPPING = "t_s: {channel: Zeit, unit: ms}\n" + "".join(
    f"{signal}: {{channel: {column}, scale: {1 / factor!r}, unit: {unit}}}\n"
    for signal, (column, factor, unit) in FOREIGN.items())


def _decimal_comma(x: float) -> str:
    return "" if not math.isfinite(x) else repr(float(x)).replace(".", ",")


def _write_foreign_csv(path: Path, columns: dict[str, np.ndarray], every: int = 2) -> dict[str, np.ndarray]:
    """Every ``every``-th row of ``columns`` in the foreign format; returns the native columns as written."""
    k = np.arange(0, columns["t_s"].size, every)
    native = {"Zeit": np.round(columns["t_s"][k] * 1e3, 6)}
    for signal, (column, factor, _) in FOREIGN.items():
        native[column] = columns[signal][k] * factor
    lines = [";".join(native)]
    lines += [";".join(_decimal_comma(native[c][i]) for c in native) for i in range(k.size)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return {c: np.array([float(_decimal_comma(v).replace(",", ".") or "nan") for v in native[c]]) for c in native}


def test_a_foreign_csv_with_a_mapping_is_resampled_like_np_interp_and_replays(files, tmp_path):
    from hybridcert.observer.mdf import load_mapping_file, read_mapped_csv_log

    ts = 1e-3
    columns = read_measurement_log(files["log"], ts).columns
    log = tmp_path / "fremd.csv"
    native = _write_foreign_csv(log, columns)
    mapping_file = tmp_path / "mapping.yaml"
    mapping_file.write_text(FOREIGN_MAPPING)

    # the resampled columns are np.interp of the native ones, scaled (separator and decimal comma detected)
    resampled = read_mapped_csv_log(log, load_mapping_file(mapping_file), ts, method="linear")
    t_native = native["Zeit"] * 1e-3
    grid = resampled.columns["t_s"]
    assert grid[0] == 0.0 and grid[-1] == pytest.approx(t_native[-1]) and resampled.report.n_missing_rows == 0
    for signal, (column, factor, unit) in FOREIGN.items():
        expect = (1 / factor) * np.interp(grid, t_native, native[column])
        assert_array_equal(resampled.columns[signal], expect if factor != 1.0 else np.interp(grid, t_native,
                                                                                              native[column]))
        report = next(c for c in resampled.report.channels if c.map.signal == signal)
        assert report.unit == unit and report.native_step_s == pytest.approx(2e-3) and report.n_native == t_native.size
    # every other grid point is a native sample: there the linear resampling gives back the 1 ms log within rounding
    for signal in FOREIGN:
        on_native, one_ms = resampled.columns[signal][::2], columns[signal][: grid.size : 2]
        finite = np.isfinite(one_ms)
        assert_allclose(on_native[finite], one_ms[finite], rtol=1e-12, atol=1e-6)  # Pa via bar: 5e-9 Pa

    # through the CLI, with the separator and decimal given; the estimates against the 1 ms native replay
    out = tmp_path / "out"
    result = _replay(files["gains"], log, out, "--mapping", str(mapping_file), "--separator", ";", "--decimal", ",")
    assert result.exit_code == 0, result.output
    assert "resampled by linear" in result.stdout and "MotDrehzahl" in result.stdout
    mine = read_estimates_csv(out / "estimates.csv")
    reference = tmp_path / "ref"
    assert _replay(files["gains"], files["log"], reference).exit_code == 0
    theirs = read_estimates_csv(reference / "estimates.csv")
    n = mine["t_s"].size
    assert_array_equal(mine["t_s"], theirs["t_s"][:n])
    torque_scale = float(np.max(np.abs(theirs["T_hs_hat_N_m"])))
    err = np.abs(mine["T_hs_hat_N_m"] - theirs["T_hs_hat_N_m"][:n])
    print(f"max |T_hs^ 2 ms mapped - 1 ms native| = {err.max():.4g} N m of {torque_scale:.4g} N m; "
          f"modes agree {np.mean(mine['mode_hat'] == theirs['mode_hat'][:n]):.4f}")
    assert err.max() <= 0.05 * torque_scale
    assert np.mean(mine["mode_hat"] == theirs["mode_hat"][:n]) >= 0.99


def test_a_foreign_csv_defect_is_one_line_naming_row_and_column(files, tmp_path):
    columns = read_measurement_log(files["log"], 1e-3).columns
    log = tmp_path / "fremd.csv"
    _write_foreign_csv(log, columns)
    lines = log.read_text().splitlines()
    fields = lines[4].split(";")
    fields[2] = "1,2x"
    lines[4] = ";".join(fields)
    log.write_text("\n".join(lines) + "\n")
    mapping_file = tmp_path / "mapping.yaml"
    mapping_file.write_text(FOREIGN_MAPPING)
    result = _replay(files["gains"], log, tmp_path / "out", "--mapping", str(mapping_file))
    _assert_one_error_line(result, tmp_path / "out", "row 4 (line 5), column 'MotMom'", "'1,2x' is not a number")
    mapping_file.write_text(FOREIGN_MAPPING.replace("MotDrehzahl", "MotDrehzal"))
    result = _replay(files["gains"], log, tmp_path / "out", "--mapping", str(mapping_file))
    _assert_one_error_line(result, tmp_path / "out", "column not found in the header: 'MotDrehzal' (for "
                           "omega_m_rad_s; close names: MotDrehzahl, RadDrehzahl)")
