"""The base layer every package of hybridcert may import, the numpy-only runtime observer included.

It holds what the edges of every package share: the input-error root class, reading a YAML or JSON mapping with
one-line errors that name the file (and the line), merging a partial document into defaults key by key, the
one-line form of a pydantic validation error, writing files atomically, and building native libraries (the cache
folder, the compiler, an atomic compile). It imports nothing of hybridcert's and no third-party package but PyYAML
(pydantic errors are read through their ``errors()`` method, not imported).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shlex
import shutil
import subprocess
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import yaml

__all__ = [
    "CACHE_DIR_ENV",
    "COMPILER_ENV",
    "COMPILE_ENV",
    "DEFAULT_COMPILERS",
    "HybridcertInputError",
    "atomic_write",
    "cache_root",
    "compilation_enabled",
    "compile_shared_library",
    "deep_merge",
    "file_mode",
    "find_compiler",
    "missing_folders",
    "read_mapping",
    "remove_folders",
    "validation_error_line",
]


class HybridcertInputError(ValueError):
    """Bad user input (a file, a field, a name). The message is one line, fit for a terminal.

    Every input error of the toolkit subclasses it (the runtime observer's too), so a caller, the command line
    among them, can turn any of them into one line and exit code 2.
    """


# ---------------------------------------------------------------------------------------------------------------
# reading


def _yaml_loader() -> type:
    return getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def read_mapping(path: str | Path, what: str, error: type[HybridcertInputError] = HybridcertInputError,
                 *, empty_ok: bool = True) -> dict[str, Any]:
    """Read a YAML (or, by suffix ``.json``, JSON) file whose top level is a mapping.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    what : str
        What the file is, for the messages ("parameter file", "spec file", "gain file", ...).
    error : type
        The :class:`HybridcertInputError` subclass to raise.
    empty_ok : bool
        An empty file reads as ``{}``; otherwise it is an error.

    Returns
    -------
    dict
        The document.

    Raises
    ------
    HybridcertInputError
        Of type ``error``, one line naming the file: not found, unreadable, not valid YAML/JSON (with the line),
        or a top level that is not a mapping.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not a {what}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"{path}: cannot read {what} ({err.__class__.__name__})") from None
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise error(f"{path}: not valid JSON at line {err.lineno}") from None
    else:
        try:
            data = yaml.load(text, Loader=_yaml_loader())
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else ""
            raise error(f"{path}: not valid YAML{where}") from None
    if data is None and empty_ok:
        return {}
    if not isinstance(data, dict):
        raise error(f"{path}: top level must be a mapping (a {what})")
    return data


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any], source: str,
               error: type[HybridcertInputError] = HybridcertInputError,
               _path: tuple[str, ...] = ()) -> dict[str, Any]:
    """Merge a partial document into a complete one, key by key.

    Parameters
    ----------
    base : Mapping
        The complete document (the defaults): it defines which keys exist.
    override : Mapping
        The partial document. A key that ``base`` does not have is an error; a mapping in ``base`` is merged
        recursively, except that ``None`` replaces it (an optional section switched off).
    source : str
        Where ``override`` came from, for the message (a file name, "command line").
    error : type
        The :class:`HybridcertInputError` subclass to raise.

    Returns
    -------
    dict
        A new document; neither argument is changed.

    Raises
    ------
    HybridcertInputError
        Of type ``error``: ``"<source>: unknown key 'a.b'"`` or ``"<source>: 'a' must be a mapping"``.
    """
    merged = dict(base)
    for key, value in override.items():
        where = ".".join((*_path, str(key)))
        if key not in base:
            raise error(f"{source}: unknown key '{where}'")
        if isinstance(base[key], Mapping) and value is not None:
            if not isinstance(value, Mapping):
                raise error(f"{source}: '{where}' must be a mapping")
            merged[key] = deep_merge(base[key], value, source, error, (*_path, str(key)))
        else:
            merged[key] = value
    return merged


def validation_error_line(err: Any, source: str) -> str:
    """One line for a pydantic ``ValidationError``: the first error, where it is, what was given.

    Parameters
    ----------
    err : pydantic.ValidationError
        Read through its ``errors()`` method only.
    source : str
        The file or origin of the document, for the message.

    Returns
    -------
    str
        ``"<source>: unknown key 'a.b'"`` or ``"<source>: a.b: <message> (got <value>) (+N more)"``.
    """
    errors = err.errors()
    first = errors[0]
    where = ".".join(str(p) for p in first["loc"])
    if first["type"] == "extra_forbidden":
        return f"{source}: unknown key '{where}'"
    value = first.get("input")
    got = "" if isinstance(value, dict) else f" (got {value!r})"
    msg = first["msg"]
    if isinstance(value, float) and not math.isfinite(value):
        msg = "must be a finite number"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{source}: {where}: {msg}{got}{more}"


# ---------------------------------------------------------------------------------------------------------------
# writing


def file_mode() -> int:
    """The mode of an ordinary new file under the current umask (0644 under umask 022)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file next to ``path``; on success rename it over ``path``, on error remove it.

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write; its folder is created if needed.
    mode : str
        ``"w"`` (text) or ``"wb"`` (bytes).
    **kwargs
        Passed to :func:`open` (``encoding``, ``newline``).

    Yields
    ------
    file object
        The temporary file. The result has the mode of any new file (:func:`file_mode`), not ``mkstemp``'s 0600,
        and nothing half-written is ever left at ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def missing_folders(path: str | Path) -> list[Path]:
    """The folders of ``path`` (itself included) that do not exist yet, deepest first: what a write creates.

    Parameters
    ----------
    path : str or pathlib.Path
        A folder to be written to.

    Returns
    -------
    list of pathlib.Path
        For :func:`remove_folders` after a failed write.
    """
    out: list[Path] = []
    for folder in (Path(path), *Path(path).parents):
        if folder.exists():
            break
        out.append(folder)
    return out


def remove_folders(folders: list[Path]) -> None:
    """Remove the folders a failed write created (deepest first), stopping at the first that is not empty.

    Parameters
    ----------
    folders : list of pathlib.Path
        As returned by :func:`missing_folders` before the write.
    """
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:
            break


# ---------------------------------------------------------------------------------------------------------------
# native libraries (the compiled plant and the C engine of the observer share the cache and the compiler)

CACHE_DIR_ENV = "HYBRIDCERT_CACHE_DIR"
"""Environment variable: the folder of cached compiled libraries (default ``$XDG_CACHE_HOME/hybridcert``)."""
COMPILER_ENV = "HYBRIDCERT_CC"
"""Environment variable: the C compiler command (split like a shell would)."""
COMPILE_ENV = "HYBRIDCERT_COMPILE"
"""Environment variable: ``0``, ``false``, ``no`` or ``off`` disables compilation."""
DEFAULT_COMPILERS: tuple[str, ...] = ("gcc", "cc")
"""Compilers looked up on ``PATH`` when ``HYBRIDCERT_CC`` is not set, in order."""


def compilation_enabled() -> bool:
    """False when the environment variable ``HYBRIDCERT_COMPILE`` is ``0``, ``false``, ``no`` or ``off``.

    Returns
    -------
    bool
    """
    return os.environ.get(COMPILE_ENV, "1").strip().lower() not in {"0", "false", "no", "off"}


def cache_root() -> Path:
    """The folder of cached compiled libraries: ``HYBRIDCERT_CACHE_DIR``, else ``$XDG_CACHE_HOME/hybridcert``, else
    ``~/.cache/hybridcert``.

    Returns
    -------
    pathlib.Path
    """
    explicit = os.environ.get(CACHE_DIR_ENV)
    if explicit:
        return Path(explicit).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "hybridcert"


def find_compiler() -> list[str] | None:
    """The C compiler command.

    Returns
    -------
    list of str or None
        ``HYBRIDCERT_CC`` split like a shell would (None if its program is not found), else the first of
        :data:`DEFAULT_COMPILERS` on ``PATH``, else None.
    """
    explicit = os.environ.get(COMPILER_ENV)
    if explicit:
        command = shlex.split(explicit)
        return command if command and shutil.which(command[0]) else None
    for name in DEFAULT_COMPILERS:
        path = shutil.which(name)
        if path:
            return [path]
    return None


def compile_shared_library(compiler: Sequence[str], flags: Sequence[str], source: str, library: Path,
                           timeout_s: float) -> None:
    """Compile C ``source`` into the shared library ``library``: temporary files beside it, then an atomic rename.

    A concurrent process never loads a half-written library; the source is kept beside the library
    (``library.with_suffix(".c")``) for inspection.

    Parameters
    ----------
    compiler : sequence of str
        The compiler command (:func:`find_compiler`).
    flags : sequence of str
        Compiler flags (``-shared -fPIC`` among them).
    source : str
        The C translation unit.
    library : pathlib.Path
        Where the library goes (its folder is created).
    timeout_s : float
        The longest the compiler may run [s].

    Raises
    ------
    OSError
        The compiler failed (its first line of output is in the message) or the files cannot be written.
    """
    library.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_src = tempfile.mkstemp(prefix=f".{library.stem}-", suffix=".c", dir=library.parent)
    tmp_lib = tmp_src[:-2] + ".so.tmp"
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(source)
        cmd = [*compiler, *flags, tmp_src, "-o", tmp_lib, "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
        if done.returncode != 0:
            first = (done.stderr.strip().splitlines() or ["(no output)"])[0]
            raise OSError(f"{shlex.join(compiler)} exited with {done.returncode}: {first}")
        os.chmod(tmp_src, file_mode())
        os.replace(tmp_lib, library)
        os.replace(tmp_src, library.with_suffix(".c"))
    finally:
        for leftover in (tmp_src, tmp_lib):
            if os.path.exists(leftover):
                os.unlink(leftover)
