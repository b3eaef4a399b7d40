"""Write files atomically: to a temporary name in the same folder, then rename. Nothing half-written is left."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", **kwargs) -> Iterator[IO]:
    """Open a temporary file next to ``path``; on success rename it over ``path``, on error remove it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def missing_folders(path: str | Path) -> list[Path]:
    """The folders of ``path`` (itself included) that do not exist yet, deepest first: what a write creates."""
    out: list[Path] = []
    for folder in (Path(path), *Path(path).parents):
        if folder.exists():
            break
        out.append(folder)
    return out


def remove_folders(folders: list[Path]) -> None:
    """Remove the folders a failed write created (deepest first), stopping at the first that is not empty."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:
            break
