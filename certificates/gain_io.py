"""Reading a gain file (YAML) with the standard library's YAML loader only: no solver, no CasADi."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hybridcert.base import HybridcertInputError
from hybridcert.observer.gains import ObserverConfigError, read_gain_document

SCHEMA_VERSION = 1


class GainFileError(HybridcertInputError):
    """An unreadable or malformed gain file."""


def read_gain_file(path: str | Path) -> dict[str, Any]:
    """The gain file as plain data; one-line :class:`GainFileError` when it is missing, unreadable or not ours."""
    path = Path(path)
    try:
        doc = read_gain_document(path)
    except ObserverConfigError as err:
        raise GainFileError(str(err)) from None
    if not isinstance(doc, dict) or "certificates" not in doc or "modes" not in doc:
        raise GainFileError(f"{path}: not a hybridcert gain file (no 'modes' or 'certificates')")
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise GainFileError(f"{path}: schema_version {doc.get('schema_version')!r} (this tool reads {SCHEMA_VERSION})")
    return doc
