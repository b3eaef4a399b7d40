"""Regenerate the example logs of the README tour: ``drive.mf4``, ``drive.csv`` and ``bus.mf4`` in this folder.

    .venv/bin/python examples/make_logs.py

One short tip-out of the bundled car (the paper's Fig. 10 brought forward: drive at 60 N m, brake and regen at
1 s, 2 s in all), simulated and measured with sensor noise (seed 7), then written as three loggers would:

- ``drive.mf4``: MDF4 with decoded channels, each at its own rate and in its own unit (torque command and motor
  torque at 100 Hz in N m, motor speed at 1 kHz in rpm, wheel speed at 500 Hz in km/h, brake pressure at 200 Hz
  in bar); ``channels.yaml`` maps them.
- ``drive.csv``: another tool's CSV: ``;`` separated, ``,`` decimals, time in ms, a row every 2 ms, its own column
  names; ``csv-channels.yaml`` maps them.
- ``bus.mf4``: MDF4 bus logging, the raw CAN frames as a CAN logger writes them (``CAN_DataFrame``), encoded by
  ``ev_powertrain.dbc``; ``replay --dbc ev_powertrain.dbc --mapping bus-channels.yaml`` decodes and maps them.

Each file is read back through the replay's own readers and compared with the 1 kHz measurements before the
script ends. The files are the same on every run (fixed seed, fixed start time).
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path

import asammdf
import numpy as np
from asammdf import Signal, Source
from asammdf.blocks import v4_constants as v4c
from asammdf.blocks.v4_blocks import FileHistory

from hybridcert.models.parameters import load_params
from hybridcert.models.plant import build_plant
from hybridcert.models.scenarios import get_scenario
from hybridcert.models.sensors import measure
from hybridcert.models.simulate import simulate
from hybridcert.observer.mdf import (
    csv_options_from_document,
    load_mapping_file,
    read_mapped_csv_log,
    read_mdf_log,
)

HERE = Path(__file__).resolve().parent
SEED = 7
SCENARIO = {"tip_out_time_s": 1.0, "duration_s": 2.0}
START = datetime(2024, 5, 14, 9, 30, tzinfo=UTC)  # the logs' start time, fixed so that the files do not change
RPM = 60 / (2 * math.pi)  # rpm per rad/s
BAR = 1e-5  # bar per Pa


def save(mdf: asammdf.MDF, path: Path) -> None:
    """Save with one file-history entry of the fixed start time (asammdf would stamp the time of saving)."""
    history = FileHistory()
    history.time_stamp = START
    history.comment = ("<FHcomment><TX>created by examples/make_logs.py</TX><tool_id>hybridcert</tool_id>"
                       "<tool_vendor>hybridcert</tool_vendor><tool_version>1</tool_version></FHcomment>")
    mdf.file_history.append(history)
    mdf.save(path, overwrite=True, add_history_block=False)
    mdf.close()


def tip_out() -> tuple[dict[str, np.ndarray], float]:
    """The measured 1 kHz tip-out (the columns of measurements.csv) and the car's tyre radius."""
    params = load_params()
    result = simulate(build_plant(params), get_scenario("tip-out", **SCENARIO))
    return measure(result, params.sensors, seed=SEED).columns, params.wheel.radius_m


def native(columns: dict[str, np.ndarray], radius_m: float) -> dict[str, tuple[int, str, np.ndarray]]:
    """Per logged channel: (every n-th 1 kHz sample, unit, values in that unit)."""
    kmh = 3.6 * radius_m  # km/h per rad/s of the wheel
    return {
        "MotTrqCmd": (10, "N m", columns["T_m_ref_N_m"]),
        "MotTrq": (10, "N m", columns["T_m_N_m"]),
        "MotSpd": (1, "rpm", columns["omega_m_rad_s"] * RPM),
        "WheelSpeedFL": (2, "km/h", columns["omega_w_rad_s"] * kmh),
        "BrkPrsFL": (5, "bar", columns["p_FW_Pa"] * BAR),
    }


def write_drive_mf4(path: Path, columns: dict[str, np.ndarray], radius_m: float) -> None:
    """Decoded channels, one channel group per rate (as a measurement system records them)."""
    t = columns["t_s"]
    groups: dict[int, list[Signal]] = {}
    for name, (every, unit, x) in native(columns, radius_m).items():
        groups.setdefault(every, []).append(
            Signal(np.asarray(x[::every], dtype=np.float64), t[::every], name=name, unit=unit))
    mdf = asammdf.MDF(version="4.10")
    mdf.header.start_time = START
    for every in sorted(groups):
        mdf.append(groups[every], acq_name=f"{1000 // every} Hz")
    save(mdf, path)


def _cell(value: float, digits: int) -> str:
    return f"{value:.{digits}f}".rstrip("0").rstrip(".").replace(".", ",") or "0"


def write_drive_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Every second sample, German column names, time in ms, ';' and ',' (as a European test bench writes it)."""
    rows = ["Zeit;MotMomSoll;MotMom;MotDrehzahl;RadDrehzahl;Bremsdruck"]
    for k in range(0, columns["t_s"].size, 2):
        rows.append(";".join((
            str(round(1000 * columns["t_s"][k])),
            _cell(columns["T_m_ref_N_m"][k], 4),
            _cell(columns["T_m_N_m"][k], 4),
            _cell(columns["omega_m_rad_s"][k] * RPM, 3),
            _cell(columns["omega_w_rad_s"][k], 4),
            _cell(columns["p_FW_Pa"][k] * BAR, 3),
        )))
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")


# CAN frames: (id, period in 1 kHz samples, offset of the first frame [s], signals: (name, start byte, bytes,
# signed, factor, values in the DBC's unit)); the layout is that of ev_powertrain.dbc (little-endian).
def frames(columns: dict[str, np.ndarray], radius_m: float) -> list[tuple[int, int, float, list[tuple]]]:
    kmh = 3.6 * radius_m
    return [
        (0x100, 10, 0.0002, [("MotorTorqueRequest", 0, 2, True, 0.0625, columns["T_m_ref_N_m"])]),
        (0x101, 1, 0.0004, [("MotorTorque", 0, 2, True, 0.0625, columns["T_m_N_m"]),
                            ("MotorSpeed", 2, 4, True, 0.01, columns["omega_m_rad_s"] * RPM)]),
        (0x200, 2, 0.0006, [("WheelSpeedFL", 0, 2, False, 0.01, columns["omega_w_rad_s"] * kmh),
                            ("WheelSpeedFR", 2, 2, False, 0.01, columns["omega_w_rad_s"] * kmh)]),
        (0x210, 5, 0.0008, [("BrakePressureFL", 0, 2, True, 0.01, columns["p_FW_Pa"] * BAR)]),
    ]


def write_bus_mf4(path: Path, columns: dict[str, np.ndarray], radius_m: float) -> None:
    """Raw CAN frames in one ``CAN_DataFrame`` channel group, time-ordered, as a CAN logger's bus logging."""
    t_grid = columns["t_s"]
    times, ids, payloads = [], [], []
    for can_id, every, offset, signals in frames(columns, radius_m):
        rows = np.arange(0, t_grid.size, every)
        data = np.zeros((rows.size, 8), dtype=np.uint8)
        for _name, byte, size, signed, factor, values in signals:
            raw = np.round(values[rows] / factor).astype(np.int64)
            kind = f"<{'i' if signed else 'u'}{size}"
            info = np.iinfo(np.dtype(kind))
            if raw.min() < info.min or raw.max() > info.max:
                raise ValueError(f"{_name}: out of the DBC's range")
            data[:, byte:byte + size] = raw.astype(kind).view(np.uint8).reshape(rows.size, size)
        times.append(t_grid[rows] + offset)
        ids.append(np.full(rows.size, can_id, dtype=np.uint32))
        payloads.append(data)
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    dtype = np.dtype([("CAN_DataFrame.BusChannel", "u1"), ("CAN_DataFrame.ID", "<u4"), ("CAN_DataFrame.IDE", "u1"),
                      ("CAN_DataFrame.DLC", "u1"), ("CAN_DataFrame.DataLength", "u1"),
                      ("CAN_DataFrame.DataBytes", "u1", (8,))])
    record = np.zeros(t.size, dtype=dtype)
    record["CAN_DataFrame.BusChannel"] = 1
    record["CAN_DataFrame.ID"] = np.concatenate(ids)[order]
    record["CAN_DataFrame.DLC"] = 8
    record["CAN_DataFrame.DataLength"] = 8
    record["CAN_DataFrame.DataBytes"] = np.concatenate(payloads)[order]
    source = Source(name="CAN1", path="CAN1", comment="", source_type=v4c.SOURCE_BUS, bus_type=v4c.BUS_TYPE_CAN)
    mdf = asammdf.MDF(version="4.11")
    mdf.header.start_time = START
    mdf.append([Signal(record, t[order], name="CAN_DataFrame", source=source)], acq_name="CAN1", acq_source=source)
    save(mdf, path)


def check_read_back(columns: dict[str, np.ndarray]) -> None:
    """Each log through the replay's readers, against the 1 kHz measurements it was made from."""
    import yaml

    sample_time_s = 1e-3
    logs = {
        "drive.mf4": read_mdf_log(HERE / "drive.mf4", load_mapping_file(HERE / "channels.yaml"), sample_time_s,
                                  method="zoh"),
        "drive.csv": read_mapped_csv_log(
            HERE / "drive.csv", load_mapping_file(HERE / "csv-channels.yaml"), sample_time_s, method="zoh",
            **csv_options_from_document(yaml.safe_load((HERE / "csv-channels.yaml").read_text()), "csv-channels")),
        "bus.mf4": read_mdf_log(HERE / "bus.mf4", load_mapping_file(HERE / "bus-channels.yaml"), sample_time_s,
                                method="zoh", databases=[HERE / "ev_powertrain.dbc"]),
    }
    # a held sample is at most one native period (10 ms) old: it must equal one of the last 11 measured samples
    # within the DBC's step or the CSV's digits
    for name, log in logs.items():
        read = log.columns
        k = np.rint(read["t_s"] / sample_time_s).astype(int)
        for signal, tol in (("T_m_ref_N_m", 0.04), ("T_m_N_m", 0.04), ("omega_m_rad_s", 1e-3),
                            ("omega_w_rad_s", 0.006), ("p_FW_Pa", 600.0)):
            recent = np.stack([columns[signal][np.maximum(k - lag, 0)] for lag in range(11)])
            error = float(np.max(np.min(np.abs(recent - read[signal]), axis=0)))
            if not error <= tol:
                raise AssertionError(f"{name}: {signal} read back {error:.4g} from the measurement (> {tol})")
        print(f"{name}: {k.size} samples read back, t_s {read['t_s'][0]:g} to {read['t_s'][-1]:g} s")


def main() -> None:
    columns, radius_m = tip_out()
    write_drive_mf4(HERE / "drive.mf4", columns, radius_m)
    write_drive_csv(HERE / "drive.csv", columns)
    write_bus_mf4(HERE / "bus.mf4", columns, radius_m)
    check_read_back(columns)
    for name in ("drive.mf4", "drive.csv", "bus.mf4"):
        print(f"wrote examples/{name} ({(HERE / name).stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
