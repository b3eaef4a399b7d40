"""Reading a gain file for the design-time tools: through the one schema, :mod:`hybridcert.observer.gainfile`.

:func:`read_gain_file` is kept for callers that still want the plain mapping; it is the validated document's
``to_dict()``, so it holds exactly what :func:`~hybridcert.observer.gainfile.read_gain_document` accepts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hybridcert.observer.gainfile import SCHEMA_VERSION, GainDocument, GainFileError, read_gain_document

__all__ = ["SCHEMA_VERSION", "GainDocument", "GainFileError", "read_gain_document", "read_gain_file"]


def read_gain_file(path: str | Path) -> dict[str, Any]:
    """The gain file as plain data, validated by the schema.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.

    Returns
    -------
    dict
        ``read_gain_document(path).to_dict()``.

    Raises
    ------
    GainFileError
        One line naming the file and the field (or ``<path>: schema 1: re-run synthesize``).
    """
    return read_gain_document(path).to_dict()
