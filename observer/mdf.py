"""ASAM MDF4 measurement logs for replay: channels mapped to the observer's signals, resampled onto its grid.

A vehicle log (``.mf4``/``.mdf``/``.dat``) holds channels under the logger's names, each at its own rate and in its
own unit. A *mapping* says, per observer signal of :data:`.logs.SIGNAL_COLUMNS`, which channel carries it
and how to convert its physical value to the signal's SI unit:

.. math::

    x_\\mathrm{SI} = \\mathrm{scale} \\cdot x_\\mathrm{channel} + \\mathrm{offset}

given in a small YAML file (``omega_w_rad_s: {channel: WheelSpeedFL, scale: 0.10472}`` or plainly
``T_m_N_m: MotTrq``) or on the command line (``omega_w_rad_s=WheelSpeedFL*0.10472``, see :func:`parse_map_option`).

:func:`read_mdf_log` resamples every mapped channel onto one uniform grid at the gain file's sample time
:math:`T_s`: the grid points :math:`t_k = k T_s` (integer :math:`k`) inside the overlap of all channels' time ranges
(optionally narrowed by ``start_s``/``end_s``), by linear interpolation or by zero-order hold (the last native
sample at or before :math:`t_k`). A grid point inside a gap of a channel — two consecutive native samples further
apart than ``gap_steps`` times that channel's median step — is a missing sample (NaN), which the observer holds and
flags. What the resampling did is returned as a :class:`ResampleReport`.

asammdf is an optional dependency (``pip install 'hybridcert[mdf]'``), imported only when an MDF file is read.
Every defect is an :class:`MdfError` (a :class:`.logs.LogError`, hence a ``ValueError``): one line naming
the file, the channel or the signal.
"""

from __future__ import annotations

import contextlib
import csv
import difflib
import io
import logging
import math
import re
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hybridcert.base import read_mapping
from hybridcert.observer.logs import SIGNAL_COLUMNS, LogError, MeasurementLog

MDF_SUFFIXES: tuple[str, ...] = (".mf4", ".mdf", ".dat")
"""File suffixes (case-insensitive) that ``replay`` reads as MDF without ``--format mdf``."""

MDF_MAGIC: tuple[bytes, ...] = (b"MDF", b"UnFinMF")
"""How an MDF file starts: ``MDF`` finalised, ``UnFinMF`` unfinalised (as CAN loggers write while recording;
asammdf finalises it on reading)."""

RESAMPLE_METHODS: tuple[str, ...] = ("linear", "zoh")
"""Resampling methods: linear interpolation, or zero-order hold (the last native sample)."""

DEFAULT_GAP_STEPS = 3.0
"""A gap is a native step longer than this many times the channel's median step; grid points inside it are NaN."""

GRID_SNAP_RTOL = 1e-6
"""Relative tolerance (of :math:`T_s`) with which an overlap boundary counts as lying on a grid point."""

_CLOSE_NAMES = 5
_NAMES_SHOWN = 12
_FLOAT = r"[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?|[0-9]+\.(?:[eE][-+]?[0-9]+)?"
_MAP_RE = re.compile(
    rf"^\s*(?P<signal>[^=\s]+)\s*=\s*(?P<channel>.+?)"
    rf"(?:\s*\*\s*(?P<scale>[-+]?(?:{_FLOAT}))(?:\s*(?P<sign>[-+])\s*(?P<offset>{_FLOAT}))?)?\s*$"
)


class MdfError(LogError):
    """An MDF log that cannot be replayed: one line naming the file, channel or signal."""


class MdfUnavailableError(MdfError):
    """asammdf (the optional ``mdf`` extra) is not installed."""


class MdfFileError(MdfError):
    """The file is missing, unreadable, or not an ASAM MDF file."""


class MdfChannelError(MdfError):
    """A mapped channel is not in the file, or its data cannot be used (not numeric, too few samples, time order)."""


class MdfMappingError(MdfError):
    """The mapping is malformed, names an unknown observer signal, or leaves a required signal unmapped."""


class MdfTimeRangeError(MdfError):
    """The mapped channels' time ranges (with ``start_s``/``end_s``) have no grid point in common."""


@dataclass(frozen=True)
class ChannelMap:
    """Where one observer signal comes from: :math:`x_\\mathrm{SI} = \\mathrm{scale}\\,x + \\mathrm{offset}`.

    Attributes
    ----------
    signal
        The observer signal (one of :data:`.logs.SIGNAL_COLUMNS`).
    channel
        The channel name in the MDF file.
    scale
        Factor from the channel's physical unit to the signal's SI unit (e.g. ``2*pi/60`` for rpm to rad/s).
    offset
        Added after scaling, in the signal's SI unit.
    unit
        The channel's unit as the mapping states it (for a CSV column, which stores none; "" if not given). For
        the time column :data:`TIME_COLUMN` of a CSV log: ``s``, ``ms``, ``us`` or ``datetime`` (ISO 8601).
    """

    signal: str
    channel: str
    scale: float = 1.0
    offset: float = 0.0
    unit: str = ""


@dataclass(frozen=True)
class ChannelReport:
    """What resampling did to one channel.

    Attributes
    ----------
    map
        The mapping entry used.
    unit
        The channel's unit as stored in the file ("" if none).
    n_native
        Native (finite) samples in the file.
    native_step_s
        Median native time step (its reciprocal is the native rate).
    t_first_s, t_last_s
        First and last native sample time.
    n_gaps
        Native steps longer than ``gap_steps`` times the median step (non-finite samples are dropped first).
    n_missing
        Output grid points that fell inside those gaps (set to NaN).
    """

    map: ChannelMap
    unit: str
    n_native: int
    native_step_s: float
    t_first_s: float
    t_last_s: float
    n_gaps: int
    n_missing: int

    @property
    def native_rate_hz(self) -> float:
        """Native sample rate from the median step."""
        return 1.0 / self.native_step_s


@dataclass(frozen=True)
class ResampleReport:
    """What :func:`read_mdf_log` did: the output grid, the method, and per channel its rate, gaps and misses.

    Attributes
    ----------
    path
        The MDF file.
    method
        ``"linear"`` or ``"zoh"``.
    sample_time_s
        The output grid step (the gain file's sample time).
    gap_steps
        Gap threshold in native steps.
    t_start_s, t_end_s
        First and last output grid time.
    n_samples
        Output samples.
    n_missing_rows
        Output samples in which at least one signal is missing (NaN; the observer holds them).
    channels
        One :class:`ChannelReport` per signal, in the order of :data:`.logs.SIGNAL_COLUMNS`.
    """

    path: Path
    method: str
    sample_time_s: float
    gap_steps: float
    t_start_s: float
    t_end_s: float
    n_samples: int
    n_missing_rows: int
    channels: tuple[ChannelReport, ...] = field(default=())

    def lines(self) -> list[str]:
        """The report as plain text lines (a per-channel table, then a summary line)."""
        header = ("signal", "channel", "scale", "offset", "unit", "native rate", "median step", "samples",
                  "native range [s]", "gaps", "missing")
        rows = [header]
        for c in self.channels:
            rows.append((c.map.signal, c.map.channel, f"{c.map.scale:.6g}", f"{c.map.offset:.6g}", c.unit or "-",
                         f"{c.native_rate_hz:.6g} Hz", f"{1e3 * c.native_step_s:.6g} ms", str(c.n_native),
                         f"{c.t_first_s:.6g} to {c.t_last_s:.6g}", str(c.n_gaps), str(c.n_missing)))
        widths = [max(len(r[j]) for r in rows) for j in range(len(header))]
        out = [f"MDF log {self.path}: resampled by {self.method} ("
               f"{'linear interpolation' if self.method == 'linear' else 'zero-order hold'})"]
        out += ["  " + "  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip() for r in rows]
        out.append(
            f"output grid: {self.n_samples} samples every {self.sample_time_s:g} s ({1 / self.sample_time_s:.6g} Hz), "
            f"t_s {self.t_start_s:.6g} to {self.t_end_s:.6g} s (overlap of all channels); {self.n_missing_rows} "
            f"samples missing (NaN, held by the observer) in gaps longer than {self.gap_steps:g} native steps"
        )
        return out


@dataclass(frozen=True)
class MdfMeasurementLog(MeasurementLog):
    """A :class:`.logs.MeasurementLog` resampled from an MDF file, with the :class:`ResampleReport`.

    ``step_rtol`` is 0 (the grid is uniform by construction) and ``max_step_deviation`` the floating-point
    deviation of its steps.
    """

    report: ResampleReport


# ---------------------------------------------------------------------------------------------------------------
# the mapping


def _finite_number(value: Any, what: str, where: str) -> float:
    """``value`` as a finite float; a numeric string counts (PyYAML reads ``1.0e5``, without the exponent's sign,
    as a string)."""
    if isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            raise MdfMappingError(f"{where}: {what} must be a number (got {value!r})") from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MdfMappingError(f"{where}: {what} must be a number (got {value!r})")
    number = float(value)
    if not math.isfinite(number):
        raise MdfMappingError(f"{where}: {what} must be finite (got {value!r})")
    return number


TIME_COLUMN = "t_s"
"""The mapping key of a CSV log's time column (an MDF file's channels carry their own time; there it is unused)."""

TIME_UNITS: dict[str, float] = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
"""Time column units of a mapped CSV log and their factor to seconds (besides ``datetime``)."""


def _check_signal(signal: str, where: str) -> None:
    if signal != TIME_COLUMN and signal not in SIGNAL_COLUMNS:
        close = difflib.get_close_matches(signal, SIGNAL_COLUMNS, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise MdfMappingError(f"{where}: mapping for unknown observer signal '{signal}' "
                              f"(known: {', '.join(SIGNAL_COLUMNS)}){hint}")


def parse_map_option(text: str) -> ChannelMap:
    """Parse ``SIGNAL=CHANNEL[*SCALE[+OFFSET]]`` (the offset may also be ``-OFFSET``).

    Examples: ``T_m_N_m=MotTrq``, ``omega_m_rad_s=MotSpd*0.10471975512``, ``p_FW_Pa=BrkPrs*1e5``,
    ``T_m_N_m=MotTrq*1-2.5``.

    Raises
    ------
    MdfMappingError
        Malformed text, an unknown observer signal, or a zero/non-finite scale.
    """
    match = _MAP_RE.match(text)
    where = f"--map '{text}'"
    if match is None:
        raise MdfMappingError(f"{where}: expected SIGNAL=CHANNEL[*SCALE[+OFFSET]], e.g. "
                              f"omega_w_rad_s=WheelSpeedFL*0.10472")
    signal, channel = match["signal"], match["channel"].strip()
    _check_signal(signal, where)
    scale = float(match["scale"]) if match["scale"] is not None else 1.0
    offset = 0.0
    if match["offset"] is not None:
        offset = float(match["offset"]) * (-1.0 if match["sign"] == "-" else 1.0)
    if not math.isfinite(scale) or scale == 0.0 or not math.isfinite(offset):
        raise MdfMappingError(f"{where}: the scale must be finite and non-zero and the offset finite")
    return ChannelMap(signal=signal, channel=channel, scale=scale, offset=offset)


def mapping_from_document(document: Any, source: str) -> dict[str, ChannelMap]:
    """Build a mapping from a parsed YAML document (``{signal: channel}`` or ``{signal: {channel, scale, offset}}``).

    Parameters
    ----------
    document
        The YAML's top-level mapping.
    source
        Named in error messages (the file).

    Raises
    ------
    MdfMappingError
        Not a mapping, an unknown observer signal, an entry without a channel, an unknown entry key, a non-numeric
        or zero scale, a non-numeric offset.
    """
    if not isinstance(document, Mapping):
        raise MdfMappingError(f"{source}: a mapping file must be a YAML mapping of observer signal to channel "
                              f"(got {type(document).__name__})")
    out: dict[str, ChannelMap] = {}
    for signal, entry in document.items():
        signal = str(signal)
        if signal == CSV_SECTION:
            continue  # read by csv_options_from_document
        where = f"{source}: '{signal}'"
        _check_signal(signal, source)
        if isinstance(entry, str):
            entry = {"channel": entry}
        if not isinstance(entry, Mapping):
            raise MdfMappingError(f"{where}: expected a channel name or {{channel, scale, offset}} (got {entry!r})")
        unknown = sorted(set(map(str, entry)) - {"channel", "scale", "offset", "unit"})
        if unknown:
            raise MdfMappingError(f"{where}: unknown key '{unknown[0]}' (known: channel, scale, offset, unit)")
        unit = str(entry.get("unit", "") or "").strip()
        if signal == TIME_COLUMN and unit and unit not in (*TIME_UNITS, "datetime"):
            raise MdfMappingError(f"{where}: unknown time unit '{unit}' (known: {', '.join(TIME_UNITS)}, datetime)")
        channel = entry.get("channel")
        if not isinstance(channel, str) or not channel.strip():
            raise MdfMappingError(f"{where}: 'channel' must be a non-empty channel name (got {channel!r})")
        scale = _finite_number(entry.get("scale", 1.0), "'scale'", where)
        if scale == 0.0:
            raise MdfMappingError(f"{where}: 'scale' must not be 0")
        offset = _finite_number(entry.get("offset", 0.0), "'offset'", where)
        out[signal] = ChannelMap(signal=signal, channel=channel.strip(), scale=scale, offset=offset, unit=unit)
    return out


CSV_SECTION = "csv"
"""The mapping file's optional section of CSV options: ``csv: {separator: ";", decimal: ","}``."""


def csv_options_from_document(document: Any, source: str) -> dict[str, str]:
    """The ``csv`` section of a mapping document (``separator``, ``decimal``), checked; {} without one."""
    section = document.get(CSV_SECTION, {}) if isinstance(document, Mapping) else {}
    if section is None:
        return {}
    if not isinstance(section, Mapping):
        raise MdfMappingError(f"{source}: 'csv' must be a mapping of separator and decimal (got {section!r})")
    out: dict[str, str] = {}
    for key, value in section.items():
        if key not in ("separator", "decimal"):
            raise MdfMappingError(f"{source}: 'csv': unknown key '{key}' (known: separator, decimal)")
        out[str(key)] = _csv_char(value, f"{source}: 'csv.{key}'", str(key))
    return out


def _csv_char(value: Any, where: str, what: str) -> str:
    """A separator (``,``, ``;``, tab as ``\\t`` or ``tab``, ``|``) or decimal mark (``.``, ``,``), checked."""
    text = str(value)
    text = "\t" if text in ("\\t", "tab") else text
    allowed = CSV_SEPARATORS if what == "separator" else CSV_DECIMALS
    if text not in allowed:
        shown = ", ".join(repr(c) for c in allowed)
        raise MdfMappingError(f"{where}: {what} must be one of {shown} (got {value!r})")
    return text


def load_mapping_file(path: str | Path) -> dict[str, ChannelMap]:
    """Read a mapping YAML (see :func:`mapping_from_document`); errors are one-line :class:`MdfMappingError`."""
    path = Path(path)
    return mapping_from_document(read_mapping(path, "mapping file", MdfMappingError), str(path))


def build_mapping(mapping_file: str | Path | None = None, options: Sequence[str] = ()) -> dict[str, ChannelMap]:
    """The mapping from a YAML file and ``--map`` options; an option overrides the file's entry for its signal."""
    mapping = load_mapping_file(mapping_file) if mapping_file is not None else {}
    for text in options:
        entry = parse_map_option(text)
        mapping[entry.signal] = entry
    return mapping


def _normalise_mapping(path: Path, mapping: Mapping[str, ChannelMap | str]) -> dict[str, ChannelMap]:
    out: dict[str, ChannelMap] = {}
    for signal, entry in mapping.items():
        if signal == TIME_COLUMN:
            continue  # a CSV log's time column; MDF channels carry their own time
        _check_signal(signal, f"{path}: mapping")
        if isinstance(entry, str):
            entry = ChannelMap(signal=signal, channel=entry)
        elif entry.signal != signal:
            raise MdfMappingError(f"{path}: mapping entry for '{signal}' is for signal '{entry.signal}'")
        out[signal] = entry
    missing = [s for s in SIGNAL_COLUMNS if s not in out]
    if missing:
        raise MdfMappingError(f"{path}: the mapping gives no channel for required signal '{missing[0]}' (unmapped: "
                              f"{', '.join(missing)}; give it in the mapping YAML or as --map {missing[0]}=CHANNEL)")
    return {s: out[s] for s in SIGNAL_COLUMNS}


# ---------------------------------------------------------------------------------------------------------------
# reading and resampling


def _import_asammdf() -> Any:
    try:
        import asammdf
    except ImportError:
        raise MdfUnavailableError("reading MDF logs needs asammdf, which is not installed "
                                  "(pip install 'hybridcert[mdf]' or pip install asammdf)") from None
    return asammdf


@contextlib.contextmanager
def _quiet_asammdf() -> Iterator[None]:
    """Keep asammdf's log records and warnings off stderr (errors are ours, one line)."""
    logger = logging.getLogger("asammdf")
    disabled = logger.disabled
    logger.disabled = True
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.disabled = disabled


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else err.__class__.__name__


def _open_mdf(path: Path) -> Any:
    asammdf = _import_asammdf()
    if not path.exists():
        raise MdfFileError(f"{path}: log file not found")
    if path.is_dir():
        raise MdfFileError(f"{path}: is a folder, not a log file")
    try:
        with path.open("rb") as handle:
            magic = handle.read(8)
    except OSError as err:
        raise MdfFileError(f"{path}: cannot read log file ({err.strerror or err.__class__.__name__})") from None
    if not magic.startswith(MDF_MAGIC):
        raise MdfFileError(f"{path}: not an ASAM MDF file (it does not start with 'MDF' or, unfinalised, 'UnFinMF')")
    try:
        with _quiet_asammdf():
            return asammdf.MDF(str(path))
    except Exception as err:  # asammdf raises a variety of exceptions on corrupt files
        raise MdfFileError(f"{path}: not a readable ASAM MDF file ({_first_line(err)})") from None


def _close_names(channel: str, names: list[str]) -> list[str]:
    """Names of the file close to ``channel``: a case-insensitive match first, then difflib's closest."""
    lowered = {n.lower(): n for n in names}
    close = [lowered[channel.lower()]] if channel.lower() in lowered else []
    close += [n for n in difflib.get_close_matches(channel, names, n=_CLOSE_NAMES, cutoff=0.5) if n not in close]
    return close


def _unknown_channels(path: Path, entries: Sequence[ChannelMap], names: list[str]) -> MdfChannelError:
    """The one-line error for mapped channels the file lacks: each with its signal and the close names it has.

    When a channel has no close name, the line ends with the file's channels (the first :data:`_NAMES_SHOWN`).
    """
    closes = [_close_names(e.channel, names) for e in entries]
    listing = f"the file has {len(names)} channels: " + ", ".join(names[:_NAMES_SHOWN])
    listing += ", ..." if len(names) > _NAMES_SHOWN else ""
    if len(entries) == 1:
        entry, close = entries[0], closes[0]
        hint = f"close names: {', '.join(close)}" if close else listing
        return MdfChannelError(f"{path}: channel '{entry.channel}' (for {entry.signal}) not found; {hint}")
    items = "; ".join(f"'{e.channel}' (for {e.signal}" + (f"; close names: {', '.join(c)})" if c else ")")
                      for e, c in zip(entries, closes, strict=True))
    tail = f"; {listing}" if not all(closes) else ""
    return MdfChannelError(f"{path}: {len(entries)} mapped channels not found: {items}{tail}")


def _master_names(mdf: Any) -> set[str]:
    """Names that belong to master (time) channels only."""
    return set(mdf.channels_db) - set(_channel_names(mdf))


def _read_channel(mdf: Any, path: Path, entry: ChannelMap) -> tuple[np.ndarray, np.ndarray, str]:
    """Finite samples of a channel (times, physical values) and its unit."""
    if entry.channel not in mdf.channels_db or entry.channel in _master_names(mdf):
        raise _unknown_channels(path, [entry], _channel_names(mdf))
    places = mdf.channels_db[entry.channel]
    if len(places) > 1:
        groups = ", ".join(str(g) for g, _ in places)
        raise MdfChannelError(f"{path}: channel '{entry.channel}' (for {entry.signal}) is in {len(places)} channel "
                              f"groups ({groups}); map a name that is in one only (hybridcert channels lists them)")
    try:
        with _quiet_asammdf():
            signal = mdf.get(entry.channel)
    except Exception as err:
        raise MdfChannelError(f"{path}: channel '{entry.channel}' (for {entry.signal}) cannot be read "
                              f"({_first_line(err)})") from None
    samples = np.asarray(signal.samples)
    if samples.ndim != 1 or not (np.issubdtype(samples.dtype, np.number) or samples.dtype == np.bool_):
        raise MdfChannelError(f"{path}: channel '{entry.channel}' (for {entry.signal}) is not a numeric scalar "
                              f"channel (dtype {samples.dtype}, shape {samples.shape})")
    t = np.asarray(signal.timestamps, dtype=np.float64)
    x = samples.astype(np.float64)
    keep = np.isfinite(x) & np.isfinite(t)
    t, x = t[keep], x[keep]
    if t.size < 2:
        raise MdfChannelError(f"{path}: channel '{entry.channel}' (for {entry.signal}) has {t.size} finite "
                              f"sample(s); at least 2 are needed")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise MdfChannelError(f"{path}: channel '{entry.channel}' (for {entry.signal}): time does not increase at "
                              f"sample {k + 1} ({float(t[k])!r} s after {float(t[k - 1])!r} s)")
    unit = str(getattr(signal, "unit", "") or "")
    return t, x, unit


def _grid(k0: int, k1: int, sample_time_s: float) -> np.ndarray:
    """:math:`t_k = k T_s` for ``k0 <= k <= k1``: as ``k / rate`` when the rate :math:`1/T_s` is a whole number of
    Hz (so that ``t_k`` is the double nearest the decimal time, as a logger or CSV writes it), else ``k * T_s``."""
    k = np.arange(k0, k1 + 1, dtype=np.float64)
    rate_hz = round(1.0 / sample_time_s)
    if rate_hz > 0 and abs(rate_hz * sample_time_s - 1.0) <= 1e-12:
        return k / float(rate_hz)
    return k * sample_time_s


def _resample(t: np.ndarray, x: np.ndarray, grid: np.ndarray, method: str) -> np.ndarray:
    if method == "linear":
        return np.interp(grid, t, x)
    index = np.searchsorted(t, grid, side="right") - 1
    return x[np.clip(index, 0, t.size - 1)]


def _check_read_options(method: str, sample_time_s: float, gap_steps: float) -> None:
    """Reject an unknown resampling method, a sample time that is not finite and > 0, or ``gap_steps`` < 1.

    Parameters
    ----------
    method
        The resampling method, one of :data:`RESAMPLE_METHODS`.
    sample_time_s
        The output grid step, in seconds.
    gap_steps
        The gap threshold, in native steps.

    Raises
    ------
    ValueError
        Naming the first argument that is out of range.
    """
    if method not in RESAMPLE_METHODS:
        raise ValueError(f"method must be one of {', '.join(RESAMPLE_METHODS)} (got {method!r})")
    if not (math.isfinite(sample_time_s) and sample_time_s > 0):
        raise ValueError(f"sample_time_s must be a finite number > 0 (got {sample_time_s})")
    if not (math.isfinite(gap_steps) and gap_steps >= 1):
        raise ValueError(f"gap_steps must be a finite number >= 1 (got {gap_steps})")


@contextlib.contextmanager
def open_log(path: str | Path, databases: Sequence[str | Path] = ()) -> Iterator[Any]:
    """The MDF of a log, decoded with CAN databases when given; closed again on leaving the ``with`` block.

    Parameters
    ----------
    path
        The MDF file.
    databases
        DBC files: the file is bus-logged (raw CAN frames), and what is yielded is the decoded MDF
        (:func:`.can_bus.decode_bus_log`); none: the file's own channels.

    Yields
    ------
    asammdf.MDF
        The channels to read.

    Raises
    ------
    MdfError
        The file cannot be opened, or (:class:`.can_bus.CanBusError`) cannot be decoded with the databases.
    """
    path = Path(path)
    mdf = _open_mdf(path)
    opened = [mdf]
    try:
        if databases:
            from hybridcert.observer.can_bus import decode_bus_log

            opened.append(decode_bus_log(mdf, path, databases))
        yield opened[-1]
    finally:
        for each in reversed(opened):
            with contextlib.suppress(Exception), _quiet_asammdf():
                each.close()


def _master_positions(mdf: Any) -> set[tuple[int, int]]:
    """``(group, index)`` of every master (time) channel."""
    return {(int(g), int(i)) for g, i in mdf.masters_db.items()}


def _channel_names(mdf: Any) -> list[str]:
    """Every channel name of the file except those of master (time) channels, in the file's order."""
    masters = _master_positions(mdf)
    return [n for n, where in mdf.channels_db.items()
            if n and not all((int(g), int(i)) in masters for g, i in where)]


def _read_mapped_channels(path: Path, entries: Mapping[str, ChannelMap], databases: Sequence[str | Path] = ()
                          ) -> dict[str, tuple[np.ndarray, np.ndarray, str]]:
    """Open the MDF file, read every mapped channel (see :func:`_read_channel`) and close the file again.

    Parameters
    ----------
    path
        The MDF file.
    entries
        The mapping, per observer signal.
    databases
        CAN databases to decode a bus-logged file with (see :func:`open_log`).

    Returns
    -------
    dict
        Per observer signal, in the order of ``entries``: the finite native samples' times and physical values,
        and the channel's unit.

    Raises
    ------
    MdfError
        The file cannot be opened (:class:`MdfFileError`, :class:`MdfUnavailableError`) or a channel cannot be
        used (:class:`MdfChannelError`).
    """
    with open_log(path, databases) as mdf:
        names = _channel_names(mdf)
        unknown = [e for e in entries.values() if e.channel not in names]
        if unknown:
            raise _unknown_channels(path, unknown, names)
        return {s: _read_channel(mdf, path, e) for s, e in entries.items()}


def _common_grid(path: Path, entries: Mapping[str, ChannelMap],
                 channels: Mapping[str, tuple[np.ndarray, np.ndarray, str]], sample_time_s: float,
                 start_s: float | None, end_s: float | None) -> np.ndarray:
    """The output grid: the multiples of :math:`T_s` inside all channels' time ranges and the optional window.

    Overlap boundaries within :data:`GRID_SNAP_RTOL` of a multiple count as on it; the times are made by
    :func:`_grid`.

    Parameters
    ----------
    path
        The MDF file (named in the error).
    entries
        The mapping, per observer signal (its channel names appear in the error).
    channels
        Per observer signal the native times, values and unit (see :func:`_read_mapped_channels`).
    sample_time_s
        The grid step :math:`T_s`, in seconds.
    start_s, end_s
        Narrow the grid to this window, or None.

    Returns
    -------
    numpy.ndarray
        The grid times (at least one), in seconds.

    Raises
    ------
    MdfTimeRangeError
        No grid point lies in all channels' time ranges (and the window).
    """
    t_lo = max(float(t[0]) for t, _, _ in channels.values())
    t_hi = min(float(t[-1]) for t, _, _ in channels.values())
    window = ""
    if start_s is not None:
        t_lo, window = max(t_lo, float(start_s)), f" and start_s {start_s:g} s"
    if end_s is not None:
        t_hi, window = min(t_hi, float(end_s)), window + f" and end_s {end_s:g} s"
    k0 = math.ceil(t_lo / sample_time_s - GRID_SNAP_RTOL)
    k1 = math.floor(t_hi / sample_time_s + GRID_SNAP_RTOL)
    if k1 < k0:
        ranges = ", ".join(f"{entries[s].channel} {float(t[0]):.6g} to {float(t[-1]):.6g} s"
                           for s, (t, _, _) in channels.items())
        raise MdfTimeRangeError(f"{path}: the mapped channels' time ranges{window} have no common grid point "
                                f"({ranges})")
    return _grid(k0, k1, sample_time_s)


def _gap_mask(t: np.ndarray, grid: np.ndarray, gaps: np.ndarray) -> np.ndarray:
    """Which grid points lie strictly inside a gap ``(t[i], t[i + 1])`` of the native times.

    Parameters
    ----------
    t
        The channel's native times, increasing.
    grid
        The output grid, increasing.
    gaps
        Indices ``i`` of the native steps that are gaps.

    Returns
    -------
    numpy.ndarray
        A boolean mask of the grid, True for a missing sample.
    """
    missing = np.zeros(grid.size, dtype=bool)
    for i in gaps:  # grid points strictly inside (t[i], t[i + 1])
        missing[np.searchsorted(grid, t[i], side="right"):np.searchsorted(grid, t[i + 1], side="left")] = True
    return missing


def _resample_channel(entry: ChannelMap, t: np.ndarray, x: np.ndarray, unit: str, grid: np.ndarray, method: str,
                      gap_steps: float) -> tuple[np.ndarray, ChannelReport]:
    """One channel on the grid in the signal's SI unit, with NaN inside its gaps, and what was done to it.

    Parameters
    ----------
    entry
        The mapping entry (its scale and offset convert to SI; with 1 and 0 no arithmetic is done).
    t, x, unit
        The channel's finite native times, physical values and unit.
    grid
        The output grid.
    method
        ``"linear"`` or ``"zoh"`` (see :func:`_resample`).
    gap_steps
        A native step longer than this many times the median step is a gap.

    Returns
    -------
    values : numpy.ndarray
        The signal on the grid, contiguous float64.
    report : ChannelReport
        Its native rate, range, gaps and missing samples.
    """
    steps = np.diff(t)
    native_step = float(np.median(steps))
    values = _resample(t, x, grid, method)
    if entry.scale != 1.0 or entry.offset != 0.0:
        values = entry.scale * values + entry.offset
    gaps = np.flatnonzero(steps > gap_steps * native_step)
    missing = _gap_mask(t, grid, gaps)
    values = np.where(missing, np.nan, values)
    report = ChannelReport(map=entry, unit=unit, n_native=int(t.size), native_step_s=native_step,
                           t_first_s=float(t[0]), t_last_s=float(t[-1]), n_gaps=int(gaps.size),
                           n_missing=int(np.count_nonzero(missing)))
    return np.ascontiguousarray(values, dtype=np.float64), report


def _count_missing_rows(columns: Mapping[str, np.ndarray]) -> int:
    """Rows of the grid in which at least one observer signal is missing (not finite).

    Parameters
    ----------
    columns
        At least the :data:`.logs.SIGNAL_COLUMNS`, on the grid.

    Returns
    -------
    int
        The number of such rows.
    """
    stacked = np.column_stack([columns[s] for s in SIGNAL_COLUMNS])
    return int(np.count_nonzero(~np.all(np.isfinite(stacked), axis=1)))


def read_mdf_log(path: str | Path, mapping: Mapping[str, ChannelMap | str], sample_time_s: float, *,
                 method: Literal["linear", "zoh"] = "linear", start_s: float | None = None,
                 end_s: float | None = None, gap_steps: float = DEFAULT_GAP_STEPS,
                 databases: Sequence[str | Path] = ()) -> MdfMeasurementLog:
    """Read an MDF4 file and resample the mapped channels onto the observer's grid.

    Parameters
    ----------
    path
        The MDF file.
    mapping
        Per observer signal (all of :data:`.logs.SIGNAL_COLUMNS`) a :class:`ChannelMap` or a plain channel
        name (scale 1, offset 0).
    sample_time_s
        The gain file's sample time :math:`T_s`: the output grid is :math:`t_k = k T_s`.
    method
        ``"linear"`` (interpolation between the neighbouring native samples) or ``"zoh"`` (the last native sample at
        or before :math:`t_k`; exact for a channel that is piecewise constant between its samples).
    start_s, end_s
        Narrow the output to this window (inside the channels' overlap).
    gap_steps
        A native step longer than ``gap_steps`` times the channel's median step is a gap; grid points strictly
        inside it are missing (NaN) and counted in the report (default :data:`DEFAULT_GAP_STEPS`).
    databases
        DBC files for a bus-logged file (raw CAN frames): the frames are decoded first (:func:`open_log`) and the
        mapping names decoded signals (``EngineSpeed`` or ``EEC1.EngineSpeed``); none for a decoded file.

    Returns
    -------
    MdfMeasurementLog
        The columns of :data:`.logs.LOG_COLUMNS` on the grid (SI units, missing samples NaN), and the
        :class:`ResampleReport`.

    Raises
    ------
    MdfError
        One line: asammdf missing (:class:`MdfUnavailableError`); file missing or not MDF (:class:`MdfFileError`);
        unknown channel, with close names (:class:`MdfChannelError`); mapping for an unknown signal or none for a
        required one (:class:`MdfMappingError`); no grid point in all channels' time ranges
        (:class:`MdfTimeRangeError`); a database that is unreadable or decodes nothing (:class:`.can_bus.CanBusError`).

    Notes
    -----
    The grid (:func:`_grid`) runs from the first multiple of :math:`T_s` at or after the latest channel start to
    the last multiple at or before the earliest channel end (boundaries within :data:`GRID_SNAP_RTOL` of a multiple
    count as on it).
    With scale 1 and offset 0 the values are the channel's own (no arithmetic); a channel sampled exactly on the
    grid is reproduced bit for bit by either method.
    """
    path = Path(path)
    _check_read_options(method, sample_time_s, gap_steps)
    entries = _normalise_mapping(path, mapping)
    channels = _read_mapped_channels(path, entries, databases)
    return _onto_grid(path, entries, channels, float(sample_time_s), method, start_s, end_s, gap_steps)


def _onto_grid(path: Path, entries: Mapping[str, ChannelMap],
               channels: Mapping[str, tuple[np.ndarray, np.ndarray, str]], ts: float, method: str,
               start_s: float | None, end_s: float | None, gap_steps: float) -> MdfMeasurementLog:
    """The native channels resampled onto the common grid, with the report (the core of every mapped log).

    Parameters
    ----------
    path
        The log file.
    entries
        The mapping, per observer signal.
    channels
        Per observer signal its finite native times (increasing), physical values and unit.
    ts, method, start_s, end_s, gap_steps
        As for :func:`read_mdf_log`.

    Returns
    -------
    MdfMeasurementLog
        The grid columns and the :class:`ResampleReport`.
    """
    grid = _common_grid(path, entries, channels, ts, start_s, end_s)

    columns: dict[str, np.ndarray] = {"t_s": grid}
    reports: list[ChannelReport] = []
    for signal, (t, x, unit) in channels.items():
        columns[signal], channel_report = _resample_channel(entries[signal], t, x, unit, grid, method, gap_steps)
        reports.append(channel_report)

    deviation = float(np.max(np.abs(np.diff(grid) - ts)) / ts) if grid.size > 1 else 0.0
    report = ResampleReport(path=path, method=method, sample_time_s=ts, gap_steps=float(gap_steps),
                            t_start_s=float(grid[0]), t_end_s=float(grid[-1]), n_samples=int(grid.size),
                            n_missing_rows=_count_missing_rows(columns), channels=tuple(reports))
    ordered = {name: columns[name] for name in ("t_s", *SIGNAL_COLUMNS)}
    return MdfMeasurementLog(path=path, columns=ordered, sample_time_s=ts, step_rtol=0.0,
                             max_step_deviation=deviation, report=report)


def is_mdf_path(path: str | Path) -> bool:
    """Whether ``path``'s suffix is one of :data:`MDF_SUFFIXES` (case-insensitive)."""
    return Path(path).suffix.lower() in MDF_SUFFIXES


# ---------------------------------------------------------------------------------------------------------------
# listing the channels (to write a mapping)


@dataclass(frozen=True)
class ChannelInfo:
    """One channel of a log, as ``hybridcert channels`` lists it.

    Attributes
    ----------
    name
        The channel's name (for a decoded CAN signal its signal name, e.g. ``EngineSpeed``).
    aliases
        Further names the mapping may use for it (``EEC1.EngineSpeed``, ``CAN1.EEC1.EngineSpeed``).
    unit
        Its stored unit ("" if none).
    group, index
        Its channel group and index in the (decoded) file.
    n_samples
        Samples (frames, for a bus-logged channel).
    t_first_s, t_last_s
        First and last sample time (NaN without samples).
    median_step_s
        Median time step (NaN with fewer than two samples); its reciprocal is :attr:`rate_hz`.
    """

    name: str
    aliases: tuple[str, ...]
    unit: str
    group: int
    index: int
    n_samples: int
    t_first_s: float
    t_last_s: float
    median_step_s: float

    @property
    def rate_hz(self) -> float:
        """Sample rate from the median step (NaN if unknown)."""
        step = self.median_step_s
        return 1.0 / step if math.isfinite(step) and step > 0 else math.nan

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN as None)."""

        def num(x: float) -> float | None:
            return x if math.isfinite(x) else None

        return {"name": self.name, "aliases": list(self.aliases), "unit": self.unit, "group": self.group,
                "index": self.index, "samples": self.n_samples, "rate_hz": num(self.rate_hz),
                "median_step_s": num(self.median_step_s), "t_first_s": num(self.t_first_s),
                "t_last_s": num(self.t_last_s)}


def _channel_info(mdf: Any, group: int, index: int, names: list[str]) -> ChannelInfo:
    """The :class:`ChannelInfo` of channel ``index`` of ``group`` (``names``: every name that points at it)."""
    channel = mdf.groups[group].channels[index]
    with _quiet_asammdf():
        signal = mdf.get(group=group, index=index, raw=True)
    t = np.asarray(signal.timestamps, dtype=np.float64)
    name = channel.name if channel.name in names else names[0]
    step = float(np.median(np.diff(t))) if t.size >= 2 else math.nan
    return ChannelInfo(name=name, aliases=tuple(n for n in names if n != name),
                       unit=str(getattr(signal, "unit", "") or ""), group=group, index=index,
                       n_samples=int(np.asarray(signal.samples).shape[0]),
                       t_first_s=float(t[0]) if t.size else math.nan, t_last_s=float(t[-1]) if t.size else math.nan,
                       median_step_s=step)


def list_channels(path: str | Path, databases: Sequence[str | Path] = ()) -> list[ChannelInfo]:
    """Every channel of an MDF log but the time channels: decoded with CAN databases when given, raw otherwise.

    Parameters
    ----------
    path
        The MDF file.
    databases
        DBC files to decode a bus-logged file with (:func:`open_log`); none lists the file's own channels (for a
        bus log, the raw frame channels ``CAN_DataFrame.ID``, ``.DataBytes``, ...).

    Returns
    -------
    list of ChannelInfo
        In the file's order (group, then index).

    Raises
    ------
    MdfError
        The file cannot be opened, or the databases cannot decode it (one line; see :func:`open_log`).
    """
    path = Path(path)
    with open_log(path, databases) as mdf:
        masters = _master_positions(mdf)
        names_at: dict[tuple[int, int], list[str]] = {}
        for name, places in mdf.channels_db.items():
            for group, index in places:
                if name and (int(group), int(index)) not in masters:
                    names_at.setdefault((int(group), int(index)), []).append(name)
        try:
            return [_channel_info(mdf, g, i, names_at[(g, i)]) for g, i in sorted(names_at)]
        except MdfError:
            raise
        except Exception as err:
            raise MdfFileError(f"{path}: channels cannot be read ({_first_line(err)})") from None


# ---------------------------------------------------------------------------------------------------------------
# CSV logs with a mapping (other column names, units, separators, rates): resampled as an MDF log

CSV_SEPARATORS: tuple[str, ...] = (",", ";", "\t", "|")
"""Field separators of a mapped CSV log (detected from the header line unless given)."""

CSV_DECIMALS: tuple[str, ...] = (".", ",")
"""Decimal marks of a mapped CSV log (``,`` detected when the separator is not ``,`` and a cell has one)."""

_DECIMAL_COMMA = re.compile(r"\d,\d")


def detect_csv_format(header_line: str, body: str, separator: str | None = None,
                      decimal: str | None = None) -> tuple[str, str]:
    """The separator and decimal mark of a CSV log: those given, else detected.

    The separator is the first of ``;``, tab, ``|`` that the header line holds, else ``,``. The decimal mark is
    ``,`` when the separator is not ``,`` and a digit-comma-digit appears in the data, else ``.``.

    Parameters
    ----------
    header_line
        The first line.
    body
        The rest of the file.
    separator, decimal
        Given explicitly (then not detected).

    Returns
    -------
    tuple of str
        ``(separator, decimal)``.
    """
    if separator is None:
        separator = next((c for c in (";", "\t", "|") if c in header_line), ",")
    if decimal is None:
        decimal = "," if separator != "," and _DECIMAL_COMMA.search(body[:100_000]) else "."
    return separator, decimal


def _parse_time_cells(path: Path, cells: list[str], lines: list[int], entry: ChannelMap, decimal: str) -> np.ndarray:
    """The time column in seconds: numbers in ``entry.unit`` (times ``entry.scale``), or ISO 8601 datetimes from the
    first row."""
    if entry.unit == "datetime":
        try:
            stamps = np.array([np.datetime64(c.strip().replace(" ", "T"), "ns") for c in cells])
        except ValueError:
            k = next(i for i, c in enumerate(cells) if not _is_datetime(c))
            raise LogError(f"{path}: row {k + 1} (line {lines[k]}), column '{entry.channel}': '{cells[k][:40]}' is "
                           f"not an ISO 8601 date and time") from None
        return (stamps - stamps[0]).astype(np.float64) * 1e-9
    t = _parse_number_cells(path, cells, lines, entry.channel, decimal)
    factor = TIME_UNITS.get(entry.unit or "s", 1.0) * entry.scale
    return t * factor + entry.offset if (factor != 1.0 or entry.offset) else t


def _is_datetime(cell: str) -> bool:
    try:
        np.datetime64(cell.strip().replace(" ", "T"), "ns")
    except ValueError:
        return False
    return True


def _parse_number_cells(path: Path, cells: list[str], lines: list[int], column: str, decimal: str) -> np.ndarray:
    """Cells as float64: empty cells are NaN (missing); anything else not a number is a one-line error."""
    out = np.empty(len(cells), dtype=np.float64)
    for k, cell in enumerate(cells):
        text = cell.strip()
        if not text:
            out[k] = math.nan
            continue
        if decimal == ",":
            text = text.replace(",", ".")
        try:
            out[k] = float(text)
        except ValueError:
            raise LogError(f"{path}: row {k + 1} (line {lines[k]}), column '{column}': '{cell[:40]}' is not a "
                           f"number") from None
    return out


def _unknown_columns(path: Path, entries: Sequence[ChannelMap], names: list[str]) -> LogError:
    """One line naming each mapped column the header lacks, with the close names it has (else the header)."""
    parts = []
    for entry in entries:
        close = _close_names(entry.channel, names)
        parts.append(f"'{entry.channel}' (for {entry.signal}" + (f"; close names: {', '.join(close)})" if close
                                                                 else ")"))
    shown = ", ".join(names[:_NAMES_SHOWN]) + (", ..." if len(names) > _NAMES_SHOWN else "")
    what = "column" if len(entries) == 1 else f"{len(entries)} mapped columns"
    return MdfChannelError(f"{path}: {what} not found in the header: {'; '.join(parts)}; the header has: {shown}")


def read_mapped_csv_log(path: str | Path, mapping: Mapping[str, ChannelMap | str], sample_time_s: float, *,
                        separator: str | None = None, decimal: str | None = None,
                        method: Literal["linear", "zoh"] = "linear", start_s: float | None = None,
                        end_s: float | None = None, gap_steps: float = DEFAULT_GAP_STEPS) -> MdfMeasurementLog:
    """Read a CSV log with a mapping (as for MDF) and resample the mapped columns onto the observer's grid.

    Parameters
    ----------
    path
        The CSV: a header row, then one row per sample, at any (even irregular) rate.
    mapping
        Per observer signal a :class:`ChannelMap` (``channel`` is the column name), and optionally the time column
        as :data:`TIME_COLUMN` (its ``unit`` ``s``, ``ms``, ``us`` or ``datetime``; default: a column ``t_s`` in s).
    sample_time_s, method, start_s, end_s, gap_steps
        As for :func:`read_mdf_log`: the grid :math:`t_k = k T_s` inside all columns' ranges, linear or
        zero-order hold; grid points strictly inside a gap (a step over ``gap_steps`` median steps, empty cells
        dropped first) are missing (NaN) and held by the observer.
    separator, decimal
        The field separator and decimal mark; detected when None (:func:`detect_csv_format`).

    Returns
    -------
    MdfMeasurementLog
        The grid columns in SI and the :class:`ResampleReport` (units as the mapping states them).

    Raises
    ------
    LogError
        One line: file missing or not text; a mapped column not in the header (with close names); a row with too
        few fields, a cell that is not a number or a time that is missing or does not increase (row, line and
        column); the mapping errors of :func:`read_mdf_log`.
    """
    from hybridcert.observer.logs import _read_text

    path = Path(path)
    _check_read_options(method, sample_time_s, gap_steps)
    time_entry = mapping.get(TIME_COLUMN, ChannelMap(signal=TIME_COLUMN, channel=TIME_COLUMN))
    if isinstance(time_entry, str):
        time_entry = ChannelMap(signal=TIME_COLUMN, channel=time_entry)
    entries = _normalise_mapping(path, mapping)
    text = _read_text(path)
    header_line, _, body = text.partition("\n")
    sep, dec = detect_csv_format(header_line, body, separator, decimal)
    if sep == dec:
        raise LogError(f"{path}: the separator and the decimal mark are both '{sep}' (give --separator/--decimal)")
    names = [n.strip() for n in next(csv.reader([header_line], delimiter=sep))] if header_line.strip() else []
    wanted = [time_entry, *entries.values()]
    unknown = [e for e in wanted if e.channel not in names]
    if unknown:
        raise _unknown_columns(path, unknown, names)
    index = {e.channel: names.index(e.channel) for e in wanted}
    need = max(index.values()) + 1
    cells: dict[str, list[str]] = {c: [] for c in index}
    lines: list[int] = []
    reader = csv.reader(io.StringIO(body), delimiter=sep)
    for fields in reader:
        line = reader.line_num + 1
        if not fields or (len(fields) == 1 and not fields[0].strip()):
            continue
        if len(fields) < need:
            raise LogError(f"{path}: row {len(lines) + 1} (line {line}) has {len(fields)} fields, the mapped columns "
                           f"need {need} (separator '{sep}')")
        for column, i in index.items():
            cells[column].append(fields[i])
        lines.append(line)
    if not lines:
        raise LogError(f"{path}: no samples (the file has only a header row)")
    t = _parse_time_cells(path, cells[time_entry.channel], lines, time_entry, dec)
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        k = int(bad[0])
        raise LogError(f"{path}: row {k + 1} (line {lines[k]}), column '{time_entry.channel}': the time is missing")
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        k = int(back[0]) + 1
        raise LogError(f"{path}: row {k + 1} (line {lines[k]}), column '{time_entry.channel}': time {float(t[k])!r} s "
                       f"does not increase from the previous row's {float(t[k - 1])!r} s")
    channels: dict[str, tuple[np.ndarray, np.ndarray, str]] = {}
    for signal, entry in entries.items():
        x = _parse_number_cells(path, cells[entry.channel], lines, entry.channel, dec)
        keep = np.isfinite(x)
        if np.count_nonzero(keep) < 2:
            raise MdfChannelError(f"{path}: column '{entry.channel}' (for {signal}) has {np.count_nonzero(keep)} "
                                  f"number(s); at least 2 are needed")
        channels[signal] = (t[keep], x[keep], entry.unit)
    return _onto_grid(path, entries, channels, float(sample_time_s), method, start_s, end_s, gap_steps)


def load_mapping_and_csv_options(mapping_file: str | Path | None, options: Sequence[str] = ()
                                 ) -> tuple[dict[str, ChannelMap], dict[str, str]]:
    """:func:`build_mapping`, and the mapping file's ``csv`` section (:func:`csv_options_from_document`)."""
    csv_options: dict[str, str] = {}
    if mapping_file is not None:
        document = read_mapping(Path(mapping_file), "mapping file", MdfMappingError)
        csv_options = csv_options_from_document(document, str(mapping_file))
    return build_mapping(mapping_file, options), csv_options
