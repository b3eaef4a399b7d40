"""``hybridcert replay`` on ASAM MDF4 logs (observer.mdf): channels at their own rates and units, mapped and
resampled onto the observer's grid. Zero-order hold reproduces piecewise-constant channels exactly, linear
interpolation reproduces linear ramps exactly and smooth signals within :math:`h^2 \\max|f''| / 8`; a log whose
channels are on the 1 kHz grid replays to the very estimates of the equivalent CSV; gaps are NaN and held; every bad
input is one ``error:`` line, exit code 2, no output."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import asammdf
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.models.parameters import load_params
from hybridcert.models.sensors import measure
from hybridcert.models.trajectory_io import write_measurements_csv
from hybridcert.observer.logs import LOG_COLUMNS, SIGNAL_COLUMNS, read_estimates_csv, read_measurement_log
from hybridcert.observer.mdf import (
    ChannelMap,
    MdfChannelError,
    MdfError,
    MdfFileError,
    MdfMappingError,
    MdfTimeRangeError,
    MdfUnavailableError,
    build_mapping,
    parse_map_option,
    read_mdf_log,
)
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import cached_simulation, default_gain_dict

runner = CliRunner()
SAMPLE_TIME_S = 1e-3
RPM = 2 * math.pi / 60  # rad/s per rpm
KMH_PER_RAD_S = 0.295 * 3.6  # wheel speed in km/h of 1 rad/s at the nominal tyre radius
BAR = 1e5  # Pa per bar
NATIVE = {  # observer signal: (channel, decimation of the 1 kHz stream, unit, factor from SI to the channel's unit)
    "T_m_ref_N_m": ("MotTrqCmd", 10, "N m", 1.0),
    "T_m_N_m": ("MotTrq", 10, "N m", 1.0),
    "omega_m_rad_s": ("MotSpd", 1, "rpm", 1 / RPM),
    "omega_w_rad_s": ("WheelSpeedFL", 2, "km/h", KMH_PER_RAD_S),
    "p_FW_Pa": ("BrkPrsFL", 5, "bar", 1 / BAR),
}
MAPPING_YAML = f"""\
T_m_ref_N_m: MotTrqCmd
T_m_N_m: MotTrq
omega_m_rad_s: {{channel: MotSpd, scale: {RPM!r}}}
omega_w_rad_s: {{channel: WheelSpeedFL, scale: {1 / KMH_PER_RAD_S!r}}}
p_FW_Pa: {{channel: BrkPrsFL, scale: 1.0e5}}
"""


def _gain_document() -> dict:
    return default_gain_dict()


def _write_mdf(path: Path, channels: dict[str, tuple[np.ndarray, np.ndarray, str]]) -> Path:
    """An MDF 4.10 file with one channel group per channel (each its own time base)."""
    mdf = asammdf.MDF(version="4.10")
    for name, (t, x, unit) in channels.items():
        mdf.append([asammdf.Signal(np.asarray(x, dtype=np.float64), np.asarray(t, dtype=np.float64), name=name,
                                   unit=unit)])
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def _native_channels(columns: dict[str, np.ndarray], drop: tuple[str, float, float] | None = None
                     ) -> dict[str, tuple[np.ndarray, np.ndarray, str]]:
    """The 1 kHz ``columns`` as the vehicle would log them (:data:`NATIVE`), optionally without a time window."""
    k = np.arange(columns["t_s"].size)
    out = {}
    for signal, (channel, every, unit, factor) in NATIVE.items():
        rows = k[::every]
        t = rows / 1000.0
        x = columns[signal][rows] * factor
        if drop is not None and drop[0] == signal:
            keep = ~((t > drop[1]) & (t < drop[2]))
            t, x = t[keep], x[keep]
        out[channel] = (t, x, unit)
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """Gains; a noise-free multi-rate tip-out MDF (and one with a 100 ms wheel-speed gap); the noisy 1 kHz
    measurements.csv and its MDF twin; the mapping YAML."""
    folder = tmp_path_factory.mktemp("mdf")
    gains = folder / "gains.yaml"
    write_gain_file(gains, _gain_document())
    params = load_params()
    result = cached_simulation("default", "tip-out")
    truth = measure(result, params.sensors, noise=False).columns
    _write_mdf(folder / "multirate.mf4", _native_channels(truth))
    _write_mdf(folder / "gap.mf4", _native_channels(truth, drop=("omega_w_rad_s", 2.0, 2.1)))
    csv_path = folder / "measurements.csv"
    write_measurements_csv(csv_path, measure(result, params.sensors, seed=3))
    csv_cols = read_measurement_log(csv_path, SAMPLE_TIME_S).columns  # the CSV's doubles, as replay reads them
    _write_mdf(folder / "grid.mf4", {f"ch_{s}": (csv_cols["t_s"], csv_cols[s], "") for s in SIGNAL_COLUMNS})
    mapping = folder / "mapping.yaml"
    mapping.write_text(MAPPING_YAML)
    np.save(folder / "truth.npy", np.column_stack([truth[c] for c in LOG_COLUMNS]))
    return {"gains": gains, "multirate": folder / "multirate.mf4", "gap": folder / "gap.mf4", "csv": csv_path,
            "grid": folder / "grid.mf4", "mapping": mapping, "truth": folder / "truth.npy", "folder": folder}


def _truth(files) -> dict[str, np.ndarray]:
    data = np.load(files["truth"])
    return {c: data[:, j] for j, c in enumerate(LOG_COLUMNS)}


def _replay(gains: Path, log: Path, out: Path, *extra: str):
    return runner.invoke(cli.app, ["replay", str(gains), "--log", str(log), "--out", str(out), *extra])


def _mapping(files) -> dict[str, ChannelMap]:
    return build_mapping(files["mapping"])


# ---------------------------------------------------------------------------------------------------------------
# resampling: exact where it can be, bounded where it cannot


def test_zoh_reproduces_the_native_samples_exactly(files):
    log = read_mdf_log(files["multirate"], _mapping(files), SAMPLE_TIME_S, method="zoh")
    truth = _truth(files)
    k = np.arange(5001)
    assert_array_equal(log.t_s, k / 1000.0)
    for signal, (_, every, _, factor) in NATIVE.items():
        entry = _mapping(files)[signal]
        held = truth[signal][(k // every) * every] * factor  # the last native sample at or before t_k
        expected = held if entry.scale == 1.0 else entry.scale * held + entry.offset
        assert_array_equal(log.columns[signal], expected, err_msg=signal)
        assert_allclose(log.columns[signal][::every], truth[signal][::every], rtol=1e-14, atol=1e-9, err_msg=signal)
    report = log.report
    assert report.method == "zoh" and report.n_samples == 5001 and report.n_missing_rows == 0
    rates = {c.map.signal: c.native_rate_hz for c in report.channels}
    assert rates == pytest.approx({"T_m_ref_N_m": 100, "T_m_N_m": 100, "omega_m_rad_s": 1000,
                                   "omega_w_rad_s": 500, "p_FW_Pa": 200}, rel=1e-9)
    assert [c.unit for c in report.channels] == ["N m", "N m", "rpm", "km/h", "bar"]


def test_linear_interpolation_error_is_within_its_bound(files):
    """|f(t) - I_h f(t)| <= h^2/8 max|f''| (h the native step, f'' from second differences of the 1 kHz truth)."""
    log = read_mdf_log(files["multirate"], _mapping(files), SAMPLE_TIME_S, method="linear")
    truth = _truth(files)
    for signal, (_, every, _, _) in NATIVE.items():
        f = truth[signal]
        h = every * SAMPLE_TIME_S
        f2 = np.max(np.abs(np.diff(f, 2))) / SAMPLE_TIME_S**2
        bound = h**2 / 8 * f2 * 1.5 + 1e-12 * np.max(np.abs(f)) + 1e-12
        err = np.max(np.abs(log.columns[signal] - f))
        assert err <= bound, (signal, err, bound)
        if every > 1:
            assert err > 0  # it is an interpolation, not a copy of the 1 kHz truth
    assert_allclose(log.columns["omega_m_rad_s"], truth["omega_m_rad_s"], rtol=1e-14, atol=1e-12)


def test_linear_ramps_and_piecewise_constant_channels_exactly_off_grid(tmp_path):
    """Native times off the grid and different rates: linear gives a ramp exactly, zoh a step signal exactly."""
    def ramp(t: np.ndarray) -> np.ndarray:
        return 3.0 - 2.5 * t

    starts = {"a": 0.0003, "b": 0.0101, "c": 0.0, "d": 0.00071, "e": 0.0049}
    steps = {"a": 0.0137, "b": 0.002, "c": 0.00025, "d": 0.0051, "e": 0.01}
    channels = {}
    for name in starts:
        t = starts[name] + steps[name] * np.arange(int(1.0 / steps[name]))
        channels[name] = (t, ramp(t) if name != "e" else np.floor(10 * t + 0.5) % 3, "")
    path = _write_mdf(tmp_path / "ramps.mf4", channels)
    mapping = dict(zip(SIGNAL_COLUMNS, ("a", "b", "c", "d", "e"), strict=True))
    linear = read_mdf_log(path, mapping, SAMPLE_TIME_S, method="linear")
    t_lo = max(float(t[0]) for t, _, _ in channels.values())
    t_hi = min(float(t[-1]) for t, _, _ in channels.values())
    assert linear.t_s[0] == math.ceil(t_lo * 1000) / 1000 and linear.t_s[-1] == math.floor(t_hi * 1000) / 1000
    for signal in SIGNAL_COLUMNS[:4]:
        assert_allclose(linear.columns[signal], ramp(linear.t_s), rtol=1e-13, atol=1e-13, err_msg=signal)
    zoh = read_mdf_log(path, mapping, SAMPLE_TIME_S, method="zoh")
    t_e, x_e, _ = channels["e"]
    expected = x_e[np.searchsorted(t_e, zoh.t_s, side="right") - 1]
    assert_array_equal(zoh.columns["p_FW_Pa"], expected)
    window = read_mdf_log(path, mapping, SAMPLE_TIME_S, start_s=0.25, end_s=0.5)
    assert window.t_s[0] == 0.25 and window.t_s[-1] == 0.5 and window.n_samples == 251


# ---------------------------------------------------------------------------------------------------------------
# the CLI: the same estimates as the CSV, the report, gaps


def test_on_grid_mdf_replays_to_the_csv_estimates_exactly(files, tmp_path):
    csv_out, mdf_out = tmp_path / "csv", tmp_path / "mdf"
    assert _replay(files["gains"], files["csv"], csv_out).exit_code == 0
    maps = [f"--map={s}=ch_{s}" for s in SIGNAL_COLUMNS]
    for method in ("linear", "zoh"):
        result = _replay(files["gains"], files["grid"], mdf_out / method, *maps, "--resample", method)
        assert result.exit_code == 0, result.stderr
        assert (mdf_out / method / "estimates.csv").read_bytes() == (csv_out / "estimates.csv").read_bytes()
        assert f"resampled by {method}" in result.stdout and "5001 samples every 0.001 s" in result.stdout
    estimates = read_estimates_csv(csv_out / "estimates.csv")
    assert "traverse" in set(estimates["mode_hat"].tolist())


def test_multirate_replay_prints_the_report_and_finds_the_traverse(files, tmp_path):
    out = tmp_path / "out"
    result = _replay(files["gains"], files["multirate"], out, "--mapping", str(files["mapping"]),
                     "--map", "T_m_N_m=MotTrq*1+0")  # a --map overrides the file's entry
    assert result.exit_code == 0, result.stderr
    text = result.stdout
    for needle in ("resampled by linear", "MotSpd", "WheelSpeedFL", "km/h", "100 Hz", "500 Hz", "200 Hz", "1000 Hz",
                   "5001 samples every 0.001 s", "0 samples missing", "traverse", "estimated mode timeline"):
        assert needle in text, needle
    estimates = read_estimates_csv(out / "estimates.csv")
    modes = estimates["mode_hat"]
    changes = [modes[0]] + [modes[k] for k in range(1, modes.size) if modes[k] != modes[k - 1]]
    assert changes == ["positive_contact", "traverse", "negative_contact"]


def test_gaps_are_missing_and_held(files, tmp_path):
    log = read_mdf_log(files["gap"], _mapping(files), SAMPLE_TIME_S)
    wheel = {c.map.signal: c for c in log.report.channels}["omega_w_rad_s"]
    assert wheel.n_gaps == 1 and wheel.n_missing == 99 and log.report.n_missing_rows == 99
    missing = ~np.isfinite(log.columns["omega_w_rad_s"])
    assert_array_equal(np.flatnonzero(missing), np.arange(2001, 2100))
    assert all(np.all(np.isfinite(log.columns[s])) for s in SIGNAL_COLUMNS if s != "omega_w_rad_s")
    result = _replay(files["gains"], files["gap"], tmp_path / "out", "--mapping", str(files["mapping"]))
    assert result.exit_code == 0, result.stderr
    assert "99 samples missing" in result.stdout and "99 held" in result.stdout
    estimates = read_estimates_csv(tmp_path / "out" / "estimates.csv")
    assert_array_equal(estimates["held"], missing)
    wider = read_mdf_log(files["gap"], _mapping(files), SAMPLE_TIME_S, gap_steps=60)  # 100 ms < 60 * 2 ms
    assert wider.report.n_missing_rows == 0 and np.all(np.isfinite(wider.columns["omega_w_rad_s"]))


# ---------------------------------------------------------------------------------------------------------------
# bad input: one line, exit code 2, no output


def _bad_cases(files) -> dict[str, tuple[list[str], tuple[str, ...]]]:
    folder = files["folder"]
    (folder / "not_mdf.mf4").write_text("t_s,T_m_N_m\n0,1\n")
    (folder / "empty.mf4").write_bytes(b"")
    (folder / "unknown_signal.yaml").write_text(MAPPING_YAML + "omega_x_rad_s: Foo\n")
    (folder / "incomplete.yaml").write_text("\n".join(MAPPING_YAML.splitlines()[:4]) + "\n")
    (folder / "broken.yaml").write_text("T_m_N_m: {channel: MotTrq\n")
    (folder / "bad_scale.yaml").write_text(MAPPING_YAML.replace("scale: 1.0e5", "scale: lots"))
    if not (folder / "disjoint.mf4").exists():
        channels = _native_channels(_truth(files))
        t, x, unit = channels["BrkPrsFL"]
        channels["BrkPrsFL"] = (t + 10.0, x, unit)
        _write_mdf(folder / "disjoint.mf4", channels)
    mapping = ["--mapping", str(files["mapping"])]
    m = str(files["multirate"])
    return {
        "missing file": ([str(folder / "nothere.mf4"), *mapping], ("nothere.mf4", "not found")),
        "not an MDF file": ([str(folder / "not_mdf.mf4"), *mapping], ("not_mdf.mf4", "not an ASAM MDF")),
        "empty file": ([str(folder / "empty.mf4"), *mapping], ("empty.mf4", "not an ASAM MDF")),
        "unknown channel": ([m, *mapping, "--map", "omega_w_rad_s=WheelSpdFL"],
                            ("'WheelSpdFL'", "omega_w_rad_s", "close names: WheelSpeedFL")),
        "unknown signal in YAML": ([m, "--mapping", str(folder / "unknown_signal.yaml")],
                                   ("unknown_signal.yaml", "unknown observer signal 'omega_x_rad_s'")),
        "unknown signal in --map": ([m, *mapping, "--map", "p_brake=BrkPrsFL"], ("unknown observer signal 'p_brake'",)),
        "missing mapping": ([m, "--mapping", str(folder / "incomplete.yaml")], ("required signal 'p_FW_Pa'",)),
        "no mapping at all": ([m], ("needs a mapping",)),
        "no overlap": ([str(folder / "disjoint.mf4"), *mapping], ("disjoint.mf4", "no common grid point", "BrkPrsFL")),
        "window outside": ([m, *mapping, "--start-s", "6"], ("no common grid point",)),
        "bad --map syntax": ([m, *mapping, "--map", "omega_w_rad_s"], ("SIGNAL=CHANNEL",)),
        "bad --map scale": ([m, *mapping, "--map", "omega_w_rad_s=WheelSpeedFL*0"], ("scale",)),
        "broken YAML": ([m, "--mapping", str(folder / "broken.yaml")], ("broken.yaml", "not valid YAML")),
        "bad scale": ([m, "--mapping", str(folder / "bad_scale.yaml")], ("bad_scale.yaml", "'p_FW_Pa'", "number")),
        "missing mapping file": ([m, "--mapping", str(folder / "nope.yaml")], ("nope.yaml", "not found")),
        "unknown method": ([m, *mapping, "--resample", "cubic"], ("--resample", "cubic")),
        "unknown format": ([m, *mapping, "--format", "parquet"], ("--format", "parquet")),
        "partial map on a CSV": ([str(files["csv"]), "--map", "T_m_N_m=MotTrq"],
                                 ("measurements.csv", "no channel for required signal 'T_m_ref_N_m'")),
        "dbc on a CSV": ([str(files["csv"]), "--dbc", str(folder / "bus.dbc")], ("--dbc", "MDF bus logs only")),
        "resample an unmapped CSV": ([str(files["csv"]), "--resample", "zoh"], ("--resample", "mapped logs only")),
        "CSV forced as MDF": ([str(files["csv"]), *mapping, "--format", "mdf"], ("measurements.csv", "not an ASAM")),
    }


CASES = ("missing file", "not an MDF file", "empty file", "unknown channel", "unknown signal in YAML",
         "unknown signal in --map", "missing mapping", "no mapping at all", "no overlap", "window outside",
         "bad --map syntax", "bad --map scale", "broken YAML", "bad scale", "missing mapping file", "unknown method",
         "unknown format", "partial map on a CSV", "dbc on a CSV", "resample an unmapped CSV", "CSV forced as MDF")


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_one_line_exit_2_no_output(files, tmp_path, case):
    args, needles = _bad_cases(files)[case]
    out = tmp_path / "out"
    result = runner.invoke(cli.app, ["replay", str(files["gains"]), "--log", args[0], "--out", str(out), *args[1:]])
    assert result.exit_code == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert not out.exists()


def test_errors_are_value_errors_of_their_kind(files):
    mapping = _mapping(files)
    with pytest.raises(MdfFileError, match="not found"):
        read_mdf_log(files["folder"] / "nothere.mf4", mapping, SAMPLE_TIME_S)
    with pytest.raises(MdfChannelError, match="close names: MotSpd"):
        read_mdf_log(files["multirate"], {**mapping, "omega_m_rad_s": "motspd"}, SAMPLE_TIME_S)
    with pytest.raises(MdfMappingError, match="'p_FW_Pa'"):
        read_mdf_log(files["multirate"], {s: e for s, e in mapping.items() if s != "p_FW_Pa"}, SAMPLE_TIME_S)
    with pytest.raises(MdfTimeRangeError):
        read_mdf_log(files["multirate"], mapping, SAMPLE_TIME_S, start_s=2.0, end_s=1.0)
    assert issubclass(MdfError, ValueError)


def test_map_option_forms():
    assert parse_map_option("T_m_N_m=MotTrq") == ChannelMap("T_m_N_m", "MotTrq")
    assert parse_map_option("omega_w_rad_s=WheelSpeedFL*0.10472") == ChannelMap("omega_w_rad_s", "WheelSpeedFL",
                                                                                  0.10472)
    assert parse_map_option("p_FW_Pa = Brk.Prs[0] * 1e5 - 2.5e3") == ChannelMap("p_FW_Pa", "Brk.Prs[0]", 1e5, -2500)
    assert parse_map_option("T_m_N_m=MotTrq*-1+3") == ChannelMap("T_m_N_m", "MotTrq", -1.0, 3.0)


def test_missing_asammdf_is_one_clear_line(files, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "asammdf", None)  # import asammdf now raises ImportError
    with pytest.raises(MdfUnavailableError, match="needs asammdf"):
        read_mdf_log(files["multirate"], _mapping(files), SAMPLE_TIME_S)
    result = _replay(files["gains"], files["multirate"], tmp_path / "out", "--mapping", str(files["mapping"]))
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [
        "error: reading MDF logs needs asammdf, which is not installed (pip install 'hybridcert[mdf]' or pip install "
        "asammdf)"]
    assert not (tmp_path / "out").exists()
