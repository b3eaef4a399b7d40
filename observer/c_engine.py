"""The C engine of ``replay``: the generated C step, compiled once per gain file, over a whole log in one call.

:func:`engine_source` is one C99 translation unit: the header and source :func:`observer.codegen.generate` writes
for ``hybridcert codegen`` (unchanged but for their ``#include "hybridcert_observer.h"``, which the header itself
replaces) followed by :func:`observer.codegen.batch_source`, ``hybridcert_observer_run``, a loop of the step over
``n`` samples that reads five input arrays and writes the estimate arrays. :func:`build_library` compiles it into a
shared library, cached on disk: the file name holds the SHA-256 of the source, the compiler command and the flags,
so a second replay of the same gain file (in this process or any other) loads the library without compiling. A
process that compiles writes to a temporary file in the cache folder and renames it into place (``os.replace``),
so a concurrent process never loads a half-written library (the approach of ``models/compiled.py``, which cannot be
imported here: it needs CasADi, and the runtime observer imports no design-time package).

:class:`CObserverEngine` loads the library with :mod:`ctypes` and runs a log through it in one C call, so the
Python overhead is per log, not per sample. Its :meth:`~CObserverEngine.run` returns what
:meth:`observer.runtime.HybridStateObserver.run` returns (the same keys, the same missing-sample hold), equal to it
to rounding: the flags are IEEE-preserving (``-O2 -ffp-contract=off``, no ``-ffast-math``), and the only
differences are the summation order of the matrix-vector products (numpy's, and the numpy run's blocked
generator recursion).

Environment
-----------
``HYBRIDCERT_CACHE_DIR``
    Folder of the cached libraries (the observer's in its ``observer`` subfolder); default
    ``$XDG_CACHE_HOME/hybridcert``, else ``~/.cache/hybridcert``.
``HYBRIDCERT_CC``
    The C compiler command; default ``gcc``, else ``cc`` (whichever is found first on ``PATH``).
``HYBRIDCERT_COMPILE``
    ``0`` (or ``false``, ``no``, ``off``) disables compilation: the C engine is unavailable.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shlex
import subprocess
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridcert.base import (  # noqa: F401 - re-exported: the environment's names, as this module documents them
    CACHE_DIR_ENV,
    COMPILE_ENV,
    COMPILER_ENV,
    DEFAULT_COMPILERS,
    cache_root,
    compilation_enabled,
    compile_shared_library,
    find_compiler,
)
from hybridcert.observer.codegen import BATCH_FUNCTION, HEADER_FILE, SOURCE_FILE, batch_source, generate
from hybridcert.observer.gainfile import MODE_LABELS, GainDocument
from hybridcert.observer.packed import PackedObserver
from hybridcert.observer.runtime import ObserverOptions, hold_last_valid, packed_observer

COMPILE_FLAGS: tuple[str, ...] = ("-std=c99", "-O2", "-fPIC", "-shared", "-ffp-contract=off")
"""IEEE-preserving optimisation: no -ffast-math (it would reorder sums and flush denormals), no FMA contraction."""
COMPILE_TIMEOUT_S = 120.0
CACHE_SUBDIR = "observer"
LIBRARY_STEM = "hybridcert_observer"
SIGNALS: tuple[str, ...] = ("T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")
"""The input columns, in the order of the C entry point's arguments."""

_INCLUDE = f'#include "{HEADER_FILE}"'
_MODE_OBJECTS = np.array(MODE_LABELS, dtype=object)
_LOADED: dict[Path, ctypes.CDLL] = {}


class CEngineError(RuntimeError):
    """The C engine cannot run here (no compiler, compilation disabled or failed, the library unloadable).

    The message is one line, fit for a terminal.
    """


@dataclass(frozen=True)
class CBuild:
    """How the C engine's library was obtained.

    Attributes
    ----------
    library : pathlib.Path
        The shared library (its C source is kept beside it, same stem, ``.c``).
    source_sha256 : str
        The cache key: SHA-256 of the source, the compiler command and the flags.
    compiled : bool
        True when this call ran the compiler (a cold cache), false when the library came from the cache.
    codegen_s, compile_s, load_s : float
        Wall times [s] of generating the source, compiling it (0 from the cache) and loading it.
    """

    library: Path
    source_sha256: str
    compiled: bool
    codegen_s: float
    compile_s: float
    load_s: float


def cache_dir() -> Path:
    """The folder of the observer's cached libraries: ``observer`` in :func:`~hybridcert.base.cache_root`.

    Returns
    -------
    pathlib.Path
    """
    return cache_root() / CACHE_SUBDIR


def unavailable_reason() -> str | None:
    """Why the C engine cannot be built here (compilation disabled, no compiler), or None if it can be tried."""
    if not compilation_enabled():
        return f"compilation is disabled ({COMPILE_ENV}={os.environ.get(COMPILE_ENV)})"
    if find_compiler() is None:
        explicit = os.environ.get(COMPILER_ENV)
        if explicit:
            return f"the C compiler {explicit!r} ({COMPILER_ENV}) is not found"
        return f"no C compiler found ({', '.join(DEFAULT_COMPILERS)} on PATH; set {COMPILER_ENV})"
    return None


def engine_source(packed: PackedObserver) -> str:
    """The C engine of one packed observer as one translation unit: header, step, batch loop.

    Parameters
    ----------
    packed : PackedObserver
        What to generate (:func:`~hybridcert.observer.packed.pack`).

    Returns
    -------
    str
        The C99 source (double real type).
    """
    files = generate(packed, "double")
    inlined = f"/* {HEADER_FILE}: above */"
    parts = (files[HEADER_FILE], files[SOURCE_FILE].replace(_INCLUDE, inlined),
             batch_source().replace(_INCLUDE, inlined))
    return "\n".join(parts)


def source_key(source: str, compiler: Sequence[str]) -> str:
    """The cache key of a library: SHA-256 of the C source, the compiler command and the flags."""
    text = "\0".join([source, shlex.join(compiler), *COMPILE_FLAGS])
    return hashlib.sha256(text.encode()).hexdigest()


def _load(library: Path) -> ctypes.CDLL:
    lib = _LOADED.get(library)
    if lib is not None:
        return lib
    lib = ctypes.CDLL(str(library))
    run = getattr(lib, BATCH_FUNCTION)
    run.restype = None
    run.argtypes = [ctypes.c_int, ctypes.c_longlong, *([ctypes.c_void_p] * 13)]
    lib.hybridcert_observer_nx.restype = ctypes.c_int
    lib.hybridcert_observer_nx.argtypes = []
    _LOADED[library] = lib
    return lib


def build_library(packed: PackedObserver, directory: Path | None = None) -> tuple[ctypes.CDLL, CBuild]:
    """The C engine's library of ``packed``, loaded (from the on-disk cache when possible).

    Parameters
    ----------
    packed : PackedObserver
        The observer to compile.
    directory : pathlib.Path, optional
        The cache folder; default :func:`cache_dir`.

    Returns
    -------
    (ctypes.CDLL, CBuild)
        The loaded library, and how it was obtained.

    Raises
    ------
    CEngineError
        Compilation disabled, no compiler, the compiler failed, or the library cannot be loaded (a damaged cache
        entry is compiled again, once, first).
    """
    reason = unavailable_reason()
    if reason is not None:
        raise CEngineError(f"the C engine is unavailable: {reason}")
    compiler = find_compiler()
    assert compiler is not None
    t0 = time.perf_counter()
    source = engine_source(packed)
    codegen_s = time.perf_counter() - t0
    key = source_key(source, compiler)
    library = (directory if directory is not None else cache_dir()) / f"{LIBRARY_STEM}_{key[:24]}.so"
    compiled = False
    compile_s = 0.0
    for attempt in range(2):
        if attempt or not library.exists():
            t0 = time.perf_counter()
            try:
                compile_shared_library(compiler, COMPILE_FLAGS, source, library, COMPILE_TIMEOUT_S)
            except (OSError, subprocess.SubprocessError) as exc:
                raise CEngineError(f"the C engine could not be compiled: {' '.join(str(exc).split())}") from None
            compiled = True
            compile_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        try:
            lib = _load(library)
        except (OSError, AttributeError) as exc:
            if compiled:
                raise CEngineError(f"cannot load {library}: {' '.join(str(exc).split())}") from None
            continue  # a damaged cache entry: compile it again, once
        if lib.hybridcert_observer_nx() != packed.n_x:
            raise CEngineError(f"{library}: the library's state size differs from the gain file's")
        return lib, CBuild(library=library, source_sha256=key, compiled=compiled, codegen_s=codegen_s,
                           compile_s=compile_s, load_s=time.perf_counter() - t0)
    raise CEngineError(f"cannot load {library}")  # not reached: the second attempt compiles or raises


def _pointer(array: np.ndarray) -> int:
    return array.ctypes.data


class CObserverEngine:
    """The observer compiled to C, over whole logs (each :meth:`run` starts from the beginning).

    Parameters
    ----------
    gains : GainDocument or PackedObserver
        The gain file's document, or an already packed observer.
    options : ObserverOptions, optional
        Runtime settings (default :class:`~observer.runtime.ObserverOptions`); not with a packed observer, which
        carries its own.
    directory : pathlib.Path, optional
        The cache folder of the compiled library; default :func:`cache_dir`.

    Raises
    ------
    CEngineError
        The library cannot be built or loaded (see :func:`build_library`).
    """

    def __init__(self, gains: GainDocument | PackedObserver, options: ObserverOptions | None = None, *,
                 directory: Path | None = None):
        packed = packed_observer(gains, options)
        self.packed = packed
        self.options = packed.options
        self._lib, self.build = build_library(packed, directory)

    def run(self, columns: Mapping[str, np.ndarray], mode: str | None = None) -> dict[str, np.ndarray]:
        """Run over a whole log, in one C call: what ``HybridStateObserver.run`` returns after ``reset(mode)``.

        Parameters
        ----------
        columns : mapping of str to array
            ``t_s``, ``T_m_ref_N_m``, ``T_m_N_m``, ``omega_m_rad_s``, ``omega_w_rad_s``, ``p_FW_Pa`` (equal
            lengths; NaN for a missing sample, held at the last valid value of its signal and flagged in ``held``).
        mode : str, optional
            The initial mode (one of ``MODE_LABELS``); default: from the sign of the first ``T_m``.

        Returns
        -------
        dict of str to array
            Per sample: ``t_s``, ``mode_hat`` (labels), ``T_hs_hat_N_m``, ``theta_b_hat_rad``,
            ``residual_contact``, ``residual_traverse``, ``held`` (bool) and ``x_hat`` (N, n_x, physical units).
        """
        if mode is not None and mode not in MODE_LABELS:
            raise ValueError(f"unknown mode {mode!r} (known: {', '.join(MODE_LABELS)})")
        data = np.column_stack([np.asarray(columns[name], dtype=np.float64) for name in SIGNALS])
        held = ~np.all(np.isfinite(data), axis=1)
        if held.any():
            data = hold_last_valid(data)
        inputs = [np.ascontiguousarray(data[:, j]) for j in range(len(SIGNALS))]
        n = data.shape[0]
        codes = np.empty(n, dtype=np.int8)
        outputs = [np.empty(n) for _ in range(6)]  # T_hs^, theta_b^, residual_contact, residual_traverse, band, std
        x_hat = np.empty((n, self.packed.n_x))
        initial = -1 if mode is None else MODE_LABELS.index(mode)
        getattr(self._lib, BATCH_FUNCTION)(initial, n, *map(_pointer, inputs), _pointer(codes),
                                           *map(_pointer, outputs), _pointer(x_hat))
        return {"t_s": np.asarray(columns["t_s"], dtype=np.float64), "mode_hat": _MODE_OBJECTS[codes],
                "T_hs_hat_N_m": outputs[0], "theta_b_hat_rad": outputs[1], "residual_contact": outputs[2],
                "residual_traverse": outputs[3], "held": held, "x_hat": x_hat, "T_hs_band_N_m": outputs[4],
                "T_hs_std_N_m": outputs[5]}
