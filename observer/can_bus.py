"""Bus-logged MDF4 files: raw CAN frames decoded into signal channels with DBC databases.

A CAN logger writes MDF4 *bus logging* (ASAM MDF 4.1 associated standard): the frames themselves, as the channels
``CAN_DataFrame.ID``, ``.IDE``, ``.DLC``, ``.DataBytes``, ..., one sample per frame. The signals in them (engine
speed, wheel speed, ...) appear only after decoding with the bus's database. :func:`decode_bus_log` does that with
asammdf's own bus-logging extraction (:meth:`asammdf.MDF.extract_bus_logging`, which uses canmatrix to read the
DBC), giving an in-memory MDF whose channels are the decoded signals, each with its unit and the time stamps of the
frames that carried it, under three names (``EngineSpeed``, ``EEC1.EngineSpeed``, ``CAN1.EEC1.EngineSpeed``).
That MDF is then mapped and resampled exactly as a decoded MDF4 file (:func:`.mdf.read_mdf_log`).

Every defect is a :class:`CanBusError` (an :class:`.mdf.MdfError`): one line. A database that decodes no frame of
the log names the CAN ids the log holds (hex; 29-bit ids with 8 digits, 11-bit ids with 3).
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hybridcert.observer.mdf import MdfError, _first_line, _import_asammdf, _quiet_asammdf

DATABASE_SUFFIXES: tuple[str, ...] = (".dbc", ".arxml")
"""Database files asammdf (through canmatrix) reads for CAN."""

_IDS_SHOWN = 20
_ID_MASK_29 = 0x1FFF_FFFF


class CanBusError(MdfError):
    """A bus-logged MDF that cannot be decoded: a bad database, no CAN frames, or no frame the database knows."""


def _load_database(path: Path) -> Any:
    """One CAN database as a ``canmatrix.CanMatrix``, or a one-line :class:`CanBusError`.

    Parameters
    ----------
    path
        A ``.dbc`` (or ``.arxml``) file.

    Returns
    -------
    canmatrix.CanMatrix
        The database, with at least one frame.
    """
    _import_asammdf()
    from asammdf.blocks.utils import load_can_database

    if not path.is_file():
        raise CanBusError(f"{path}: CAN database not found" if not path.exists() else f"{path}: is not a file")
    if path.suffix.lower() not in DATABASE_SUFFIXES:
        raise CanBusError(f"{path}: not a CAN database (expected {' or '.join(DATABASE_SUFFIXES)})")
    try:
        with _quiet_asammdf():
            database = load_can_database(path)
    except Exception as err:  # canmatrix raises whatever its parser meets
        raise CanBusError(f"{path}: not a readable CAN database ({_first_line(err)})") from None
    if database is None or not list(getattr(database, "frames", [])):
        raise CanBusError(f"{path}: the CAN database defines no frames")
    return database


def _raw_frames(mdf: Any) -> tuple[np.ndarray, np.ndarray]:
    """The CAN ids and extended-id flags of every data frame in a bus-logged MDF (all groups).

    Parameters
    ----------
    mdf
        An open ``asammdf.MDF``.

    Returns
    -------
    ids, extended : numpy.ndarray
        Per frame the identifier (29 bits) and whether it is an extended (29-bit) id.
    """
    ids: list[np.ndarray] = []
    extended: list[np.ndarray] = []
    for group, index in mdf.channels_db.get("CAN_DataFrame.ID", ()):
        with _quiet_asammdf():
            raw = np.asarray(mdf.get("CAN_DataFrame.ID", group=group, index=index, raw=True).samples)
            try:
                ide = np.asarray(mdf.get("CAN_DataFrame.IDE", group=group, raw=True).samples).astype(bool)
            except Exception:  # no IDE channel: bit 31 of the id (or its size) tells
                ide = (raw.astype(np.uint64) & 0x8000_0000) != 0
        raw = raw.astype(np.uint64) & _ID_MASK_29
        ide = ide | (raw > 0x7FF)
        ids.append(raw)
        extended.append(ide)
    if not ids:
        return np.zeros(0, dtype=np.uint64), np.zeros(0, dtype=bool)
    return np.concatenate(ids), np.concatenate(extended)


def format_can_id(can_id: int, extended: bool) -> str:
    """A CAN id in hex: 8 digits for a 29-bit (extended) id, 3 for an 11-bit one (``0x0CF00400``, ``0x7BB``)."""
    return f"0x{can_id:08X}" if extended else f"0x{can_id:03X}"


def can_ids_seen(mdf: Any) -> list[tuple[int, bool]]:
    """The distinct CAN ids of a bus-logged MDF's data frames, 11-bit ones first, each in increasing order.

    Parameters
    ----------
    mdf
        An open ``asammdf.MDF``.

    Returns
    -------
    list of (int, bool)
        ``(id, extended)`` pairs.
    """
    ids, extended = _raw_frames(mdf)
    pairs = {(int(i), bool(e)) for i, e in zip(ids.tolist(), extended.tolist(), strict=True)}
    return sorted(pairs, key=lambda p: (p[1], p[0]))


def describe_ids(pairs: Sequence[tuple[int, bool]], shown: int = _IDS_SHOWN) -> str:
    """The ids as text for an error line: how many, of which width, then the first ``shown`` in hex.

    E.g. ``2 CAN ids (11-bit): 0x7BB, 0x7EC`` or ``54 CAN ids (9 11-bit, 45 29-bit): 0x001, ...``.
    """
    n_ext = sum(1 for _, e in pairs if e)
    n_std = len(pairs) - n_ext
    if n_ext and n_std:
        kinds = f"{n_std} 11-bit, {n_ext} 29-bit"
    else:
        kinds = "29-bit" if n_ext else "11-bit"
    listed = ", ".join(format_can_id(i, e) for i, e in pairs[:shown])
    more = f", ... ({len(pairs) - shown} more)" if len(pairs) > shown else ""
    return f"{len(pairs)} CAN id{'s' if len(pairs) != 1 else ''} ({kinds}): {listed}{more}"


def decode_bus_log(mdf: Any, path: Path, databases: Sequence[str | Path]) -> Any:
    """Decode the CAN frames of an open bus-logged MDF with the databases, by asammdf's bus-logging extraction.

    Parameters
    ----------
    mdf
        The open ``asammdf.MDF`` of the log (left open; the caller closes it).
    path
        The log file (named in errors).
    databases
        DBC files, applied to every CAN bus channel of the log.

    Returns
    -------
    asammdf.MDF
        A new in-memory MDF whose channels are the decoded signals (the caller closes it).

    Raises
    ------
    CanBusError
        A database missing or unreadable; a log without CAN data frames; no frame decoded by the databases (the
        message names the CAN ids the log holds).
    """
    loaded = [(_load_database(Path(p)), 0) for p in databases]
    if "CAN_DataFrame.ID" not in mdf.channels_db:
        raise CanBusError(f"{path}: not a CAN bus log (no CAN_DataFrame channels); decode it without --dbc")
    try:
        with _quiet_asammdf():
            decoded = mdf.extract_bus_logging({"CAN": loaded})
    except Exception as err:
        raise CanBusError(f"{path}: CAN frames cannot be decoded ({_first_line(err)})") from None
    if not any(len(group.channels) > 1 for group in decoded.groups):
        with contextlib.suppress(Exception), _quiet_asammdf():
            decoded.close()
        names = ", ".join(Path(p).name for p in databases)
        pairs = can_ids_seen(mdf)
        seen = f"the frames have {describe_ids(pairs)}" if pairs else "it holds no CAN data frames"
        raise CanBusError(f"{path}: the DBC {names} decodes nothing in this log; {seen}")
    return decoded
