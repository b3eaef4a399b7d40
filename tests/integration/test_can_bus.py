"""Bus-logged MDF4 from a real CAN logger (tests/data/css-electronics-j1939, MIT): decoding with the DBC by
asammdf's bus-logging extraction agrees with an independent decode of the raw frames by the DBC's own scaling;
``hybridcert channels`` lists the decoded (or raw) channels; a log the DBC decodes nothing in, and a mapping that
names channels the log lacks, are one ``error:`` line with exit code 2 and no output."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import asammdf
import numpy as np
import pytest
from numpy.testing import assert_array_equal
from typer.testing import CliRunner

import hybridcert.cli as cli
from hybridcert.observer.can_bus import CanBusError
from hybridcert.observer.mdf import MdfChannelError, list_channels, open_log, read_mdf_log
from hybridcert.synthesis.gainfile import write_gain_file
from tests.support import default_gain_dict

runner = CliRunner()
DATA = Path(__file__).resolve().parents[1] / "data" / "css-electronics-j1939"
DBC = DATA / "CSS-Electronics-SAE-J1939-DEMO.dbc"
PARKED = DATA / "00000001-60B621D9.MF4"  # J1939, parked truck (every value 0)
IDLING = DATA / "00000012-00000001.MF4"  # J1939, engine idling near 650 rpm
NMEA = DATA / "00000002.MF4"  # NMEA 2000: 29-bit ids the J1939 DBC does not know
UDS = DATA / "00000170.MF4"  # 11-bit UDS request/response
RPM = 2 * math.pi / 60

# name, aliases, unit, frames, median rate [Hz], first and last time [s] (as the logger stamped them)
EXPECTED_CHANNELS = {
    PARKED: [("EngineSpeed", ["CAN1.EEC1.EngineSpeed", "EEC1.EngineSpeed"], "rpm", 577, 10.0, 1.0846, 187.2046),
             ("WheelBasedVehicleSpeed", ["CAN1.CCVS1.WheelBasedVehicleSpeed", "CCVS1.WheelBasedVehicleSpeed"], "km/h",
              184, 1.0 / 1.00015, 1.1013, 186.9257)],
    IDLING: [("EngineSpeed", ["CAN1.EEC1.EngineSpeed", "EEC1.EngineSpeed"], "rpm", 12719, 100.0, 1.0299, 128.21355),
             ("WheelBasedVehicleSpeed", ["CAN1.CCVS1.WheelBasedVehicleSpeed", "CCVS1.WheelBasedVehicleSpeed"], "km/h",
              1272, 10.0, 1.0309, 128.13555)],
}


def _one_error_line(result, *fragments: str) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def _dbc_signal(name: str) -> dict:
    """A signal's layout from the DBC file itself (its SG_ line and its frame's BO_ id)."""
    text = DBC.read_text(encoding="utf-8")
    frame_id = None
    for line in text.splitlines():
        bo = re.match(r"\s*BO_\s+(\d+)\s+(\w+)\s*:", line)
        if bo:
            frame_id = int(bo[1])
        sg = re.match(rf"\s*SG_\s+{name}\s*:\s*(\d+)\|(\d+)@([01])([+-])\s*\(([^,]+),([^)]+)\)"
                      rf"\s*\[[^]]*\]\s*\"([^\"]*)\"", line)
        if sg:
            return {"frame_id": frame_id, "start": int(sg[1]), "length": int(sg[2]), "little_endian": sg[3] == "1",
                    "signed": sg[4] == "-", "factor": float(sg[5]), "offset": float(sg[6]), "unit": sg[7]}
    raise AssertionError(f"{name} not in {DBC}")


def test_the_dbc_defines_the_two_signals_as_the_tests_decode_them():
    speed = _dbc_signal("EngineSpeed")
    assert speed == {"frame_id": 2364540158, "start": 24, "length": 16, "little_endian": True, "signed": False,
                     "factor": 0.125, "offset": 0.0, "unit": "rpm"}
    wheel = _dbc_signal("WheelBasedVehicleSpeed")
    assert wheel == {"frame_id": 2566844926, "start": 8, "length": 16, "little_endian": True, "signed": False,
                     "factor": 1 / 256, "offset": 0.0, "unit": "km/h"}
    # J1939 PGNs: EEC1 0xF004, CCVS1 0xFEF1 (bit 31 of a DBC id marks it extended)
    assert (speed["frame_id"] & 0x1FFFFFFF) >> 8 & 0xFFFF == 0xF004
    assert (wheel["frame_id"] & 0x1FFFFFFF) >> 8 & 0xFFFF == 0xFEF1


def _raw_frames(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times, 29-bit ids and data bytes of every CAN data frame, read with asammdf's raw bus-logging channels."""
    with asammdf.MDF(str(path)) as mdf:
        (group, index), = mdf.channels_db["CAN_DataFrame.ID"]
        ids = mdf.get("CAN_DataFrame.ID", group=group, index=index)
        data = mdf.get("CAN_DataFrame.DataBytes", group=group)
        return (np.asarray(ids.timestamps), np.asarray(ids.samples, dtype=np.int64) & 0x1FFFFFFF,
                np.asarray(data.samples, dtype=np.int64))


def _decode_by_hand(path: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The signal from the raw frames: frames of its PGN (any source address), Intel bytes times the factor."""
    layout = _dbc_signal(name)
    t, ids, data = _raw_frames(path)
    pgn = (layout["frame_id"] & 0x1FFFFFFF) >> 8 & 0xFFFF
    mine = ((ids >> 8) & 0xFFFF) == pgn
    first = layout["start"] // 8
    raw = data[mine, first] | (data[mine, first + 1] << 8)  # 16-bit little-endian from the start byte
    return t[mine], raw * layout["factor"] + layout["offset"]


@pytest.mark.parametrize("path", [PARKED, IDLING], ids=["parked", "idling"])
@pytest.mark.parametrize("name", ["EngineSpeed", "WheelBasedVehicleSpeed"])
def test_decoded_signals_equal_an_independent_decode_of_the_raw_frames(path, name):
    t_hand, x_hand = _decode_by_hand(path, name)
    with open_log(path, [DBC]) as mdf:
        signal = mdf.get(name)
        t, x = np.asarray(signal.timestamps), np.asarray(signal.samples, dtype=np.float64)
    assert t.size == t_hand.size > 100
    assert_array_equal(t, t_hand)
    assert_array_equal(x, x_hand)  # exact: a 16-bit integer times a power of two
    if path == IDLING and name == "EngineSpeed":
        assert 640 <= x.min() and x.max() <= 660  # idling
        # a few frames by hand, byte by byte: 0.125 rpm per bit of bytes 3 (LSB) and 4
        t_raw, ids, data = _raw_frames(path)
        eec1 = np.flatnonzero(ids == 0x0CF00400)[:3]
        assert_array_equal([(data[k, 3] + 256 * data[k, 4]) / 8 for k in eec1], x[:3])
        assert_array_equal(t_raw[eec1], t[:3])
    else:
        assert name == "EngineSpeed" or np.all(x == 0)  # the truck stands still


@pytest.mark.parametrize("path", [PARKED, IDLING], ids=["parked", "idling"])
def test_channels_lists_the_decoded_signals(path):
    result = runner.invoke(cli.app, ["channels", str(path), "--dbc", str(DBC), "--format", "json"])
    assert result.exit_code == 0, result.output
    listed = json.loads(result.stdout)["channels"]
    assert [c["name"] for c in listed] == [e[0] for e in EXPECTED_CHANNELS[path]]
    for c, (_name, aliases, unit, count, rate, first, last) in zip(listed, EXPECTED_CHANNELS[path], strict=True):
        assert sorted(c["aliases"]) == aliases and c["unit"] == unit and c["samples"] == count, c
        assert c["rate_hz"] == pytest.approx(rate, rel=1e-6), c
        assert c["t_first_s"] == pytest.approx(first, abs=1e-9) and c["t_last_s"] == pytest.approx(last, abs=1e-9)
    table = runner.invoke(cli.app, ["channels", str(path), "--dbc", str(DBC)])
    assert table.exit_code == 0, table.output
    for name, aliases, unit, count, *_ in EXPECTED_CHANNELS[path]:
        row = next(line for line in table.stdout.splitlines() if f" {name} " in line)
        assert unit in row and str(count) in row
        assert all(alias in table.stdout for alias in aliases)


def test_channels_without_a_dbc_lists_the_raw_frame_channels():
    result = runner.invoke(cli.app, ["channels", str(IDLING), "--format", "json"])
    assert result.exit_code == 0, result.output
    listed = {c["name"]: c for c in json.loads(result.stdout)["channels"]}
    assert "Timestamp" not in listed  # the time channel is each channel's time base, not a channel to map
    for name in ("CAN_DataFrame.ID", "CAN_DataFrame.DataBytes", "CAN_DataFrame.IDE", "CAN_DataFrame.DLC"):
        assert listed[name]["samples"] == 57849
        assert listed[name]["rate_hz"] == pytest.approx(1000, rel=1e-6)
    assert listed["CAN_ErrorFrame"]["samples"] == 0 and listed["CAN_ErrorFrame"]["rate_hz"] is None
    assert [c.name for c in list_channels(IDLING)] == list(listed)


def _ids_by_hand(path: Path) -> list[str]:
    with asammdf.MDF(str(path)) as mdf:
        (group, index), = mdf.channels_db["CAN_DataFrame.ID"]
        ids = np.asarray(mdf.get("CAN_DataFrame.ID", group=group, index=index).samples, dtype=np.int64)
        ide = np.asarray(mdf.get("CAN_DataFrame.IDE", group=group).samples).astype(bool)
    pairs = sorted({(bool(e), int(i) & 0x1FFFFFFF) for i, e in zip(ids, ide, strict=True)})
    return [f"0x{i:08X}" if e else f"0x{i:03X}" for e, i in pairs]


@pytest.mark.parametrize("command", ["channels", "replay"])
def test_a_log_the_dbc_decodes_nothing_in_names_its_ids(command, tmp_path):
    def run(log: Path):
        if command == "channels":
            return runner.invoke(cli.app, ["channels", str(log), "--dbc", str(DBC)])
        gains = tmp_path / "gains.yaml"
        if not gains.exists():
            write_gain_file(gains, default_gain_dict())
        mapping = tmp_path / "mapping.yaml"
        mapping.write_text("T_m_ref_N_m: a\nT_m_N_m: b\nomega_m_rad_s: c\nomega_w_rad_s: d\np_FW_Pa: e\n")
        return runner.invoke(cli.app, ["replay", str(gains), "--log", str(log), "--dbc", str(DBC), "--mapping",
                                       str(mapping), "--out", str(tmp_path / "out")])

    assert _ids_by_hand(UDS) == ["0x7BB", "0x7EC"]
    line = _one_error_line(run(UDS), str(UDS), "DBC CSS-Electronics-SAE-J1939-DEMO.dbc decodes nothing",
                           "2 CAN ids (11-bit): 0x7BB, 0x7EC")
    assert line.endswith("0x7BB, 0x7EC")

    seen = _ids_by_hand(NMEA)
    assert len(seen) == 50 and all(len(i) == 10 for i in seen)  # 29-bit: eight hex digits
    _one_error_line(run(NMEA), str(NMEA), "decodes nothing", "50 CAN ids (29-bit): " + ", ".join(seen[:20]),
                    "(30 more)")
    assert not (tmp_path / "out").exists()


def test_a_mapping_naming_channels_the_log_lacks_is_one_line_with_close_names(tmp_path):
    gains = tmp_path / "gains.yaml"
    write_gain_file(gains, default_gain_dict())
    mapping = tmp_path / "mapping.yaml"
    # the J1939 log has the speeds but no motor torque, torque request or brake pressure
    mapping.write_text(f"T_m_ref_N_m: MotorTorqueRequest\nT_m_N_m: ActualMotorTorque\n"
                       f"omega_m_rad_s: {{channel: EngineSpeed, scale: {RPM!r}}}\n"
                       f"omega_w_rad_s: {{channel: WheelBasedVehicleSpd, scale: {1 / (3.6 * 0.295)!r}}}\n"
                       f"p_FW_Pa: BrakePressure\n")
    out = tmp_path / "out"
    result = runner.invoke(cli.app, ["replay", str(gains), "--log", str(IDLING), "--dbc", str(DBC), "--mapping",
                                     str(mapping), "--resample", "zoh", "--out", str(out)])
    _one_error_line(result, str(IDLING), "4 mapped channels not found", "'MotorTorqueRequest' (for T_m_ref_N_m)",
                    "'ActualMotorTorque' (for T_m_N_m)", "'BrakePressure' (for p_FW_Pa)",
                    "'WheelBasedVehicleSpd' (for omega_w_rad_s; close names: WheelBasedVehicleSpeed, "
                    "CCVS1.WheelBasedVehicleSpeed, CAN1.CCVS1.WheelBasedVehicleSpeed)",
                    "the file has 6 channels: EngineSpeed, CAN1.EEC1.EngineSpeed, EEC1.EngineSpeed")
    assert not out.exists()

    # one missing channel: the close names alone
    with pytest.raises(MdfChannelError, match=r"channel 'EngineSpd' \(for omega_m_rad_s\) not found; close names: "
                                              r"EngineSpeed, EEC1\.EngineSpeed"):
        read_mdf_log(IDLING, {"T_m_ref_N_m": "EngineSpeed", "T_m_N_m": "EngineSpeed", "omega_m_rad_s": "EngineSpd",
                              "omega_w_rad_s": "WheelBasedVehicleSpeed", "p_FW_Pa": "EEC1.EngineSpeed"},
                     1e-3, databases=[DBC])


def test_decoded_channels_map_and_resample_like_a_decoded_mdf():
    """Every signal mapped to a decoded channel (the log has no torque: this checks the path, not the observer)."""
    mapping = {"T_m_ref_N_m": "EngineSpeed", "T_m_N_m": "EEC1.EngineSpeed", "omega_m_rad_s": "CAN1.EEC1.EngineSpeed",
               "omega_w_rad_s": "WheelBasedVehicleSpeed", "p_FW_Pa": "CCVS1.WheelBasedVehicleSpeed"}
    log = read_mdf_log(IDLING, mapping, 1e-3, method="zoh", databases=[DBC])
    t_hand, x_hand = _decode_by_hand(IDLING, "EngineSpeed")
    grid = log.columns["t_s"]
    assert grid[0] == pytest.approx(1.031) and grid[-1] == pytest.approx(128.135)
    expect = x_hand[np.searchsorted(t_hand, grid, side="right") - 1]
    held = np.isfinite(log.columns["T_m_ref_N_m"])
    assert_array_equal(log.columns["T_m_ref_N_m"][held], expect[held])
    assert [c.unit for c in log.report.channels] == ["rpm", "rpm", "rpm", "km/h", "km/h"]
    assert log.report.channels[0].n_native == 12719


def test_bad_databases_are_one_line(tmp_path):
    with pytest.raises(CanBusError, match="CAN database not found"):
        list_channels(IDLING, [tmp_path / "nope.dbc"])
    text = tmp_path / "notes.txt"
    text.write_text("not a database")
    result = runner.invoke(cli.app, ["channels", str(IDLING), "--dbc", str(text)])
    _one_error_line(result, "not a CAN database")
