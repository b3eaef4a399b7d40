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
to rounding: the flags are IEEE-preserving (``-O3 -ffp-contract=off``, no ``-ffast-math``), and the only
differences are the summation order of the matrix-vector products (numpy's, and the numpy run's blocked
generator recursion).

The switch events
-----------------
After a run, :attr:`CObserverEngine.switch_events` holds the identified switches as
:attr:`HybridStateObserver.switch_events <observer.runtime.HybridStateObserver.switch_events>` does (``sample``,
``from``, ``to``, ``mechanism``), which ``verify`` reads. The generated step does not record them, so the engine's
loop (:data:`SWITCHES_SOURCE`, ``hybridcert_observer_run_switches``, in the same translation unit) does: a switch is
a sample whose mode differs from the one before it, and its mechanism is read from the step's state just before
and just after that sample, by the conditions of the generated ``decide`` on its own constants
(:data:`SWITCH_MECHANISMS`): into contact, the backlash position before the sample (at a flank: the impact's
evidence over the last three samples against ``IMPACT_EV``, else the flank timeout; near a flank with that
evidence; else the residual indicators); out of contact, the guard's filtered T_hs^ and margin after the sample
(past zero by the margin; else the relative-speed integral past its margin; else the residual indicators). The
loop reads the generated state, ``start`` and constants by name, so it follows the generated step; a test keeps
its events equal to numpy's.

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

COMPILE_FLAGS: tuple[str, ...] = ("-std=c99", "-O3", "-fPIC", "-shared", "-ffp-contract=off")
"""IEEE-preserving optimisation: no -ffast-math (it would reorder sums and flush denormals), no FMA contraction.
``-O3`` (unrolling, inlining, vectorised copies; without -ffast-math GCC reorders no floating-point sum) gives the
estimates of ``-O2`` bit for bit in a half to a third of its time (600 000 samples: 0.13 s against 0.43 s in
``scripts/bench_observer.py`` on 2 busy cores); no ``-march=native``, so that a cached library also loads on another
machine's workers."""
COMPILE_TIMEOUT_S = 120.0
ENGINES: tuple[str, ...] = ("numpy", "c", "auto")
"""What may run the observer: numpy (the reference), the C engine, or C where it can be built (else numpy)."""
CACHE_SUBDIR = "observer"
LIBRARY_STEM = "hybridcert_observer"
SIGNALS: tuple[str, ...] = ("T_m_ref_N_m", "T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "p_FW_Pa")
"""The input columns, in the order of the C entry point's arguments."""

SWITCH_MECHANISMS: tuple[str | None, ...] = (
    None,
    "guard: filtered T_hs^ past zero",
    "guard: relative-speed integral",
    "residual indicators",
    "impact evidence at the flank",
    "impact evidence near the flank",
    "flank timeout",
)
"""The mechanism of each code the switch loop writes (0: no switch at that sample): the names of
:attr:`HybridStateObserver.switch_events <observer.runtime.HybridStateObserver.switch_events>`."""
SWITCHES_FUNCTION = "hybridcert_observer_run_switches"
"""The C entry point :meth:`CObserverEngine.run` calls: the batch loop, and each sample's switch mechanism."""

SWITCHES_SOURCE = r"""/* observer/c_engine.py: the batch loop of hybridcert_observer_run, and at each sample the
 * mechanism of the switch identified there (0: none; the codes of c_engine.SWITCH_MECHANISMS), read from the
 * step's state just before and after the sample by the conditions of decide() and guard(). Returns the mode the
 * log starts in. */
static signed char hc_switch_mechanism(const hybridcert_observer_state *s, int before, hc_real theta_before,
                                       hc_real ev1, hc_real ev2, hc_real r_c, hc_real r_t)
{
    if (before == TRAV) {
        const hc_real d = r_t - r_c;
        const hc_real evidence = d + ev1 + ev2;
        if (fabs((double)theta_before) >= (double)ALPHA_FLANK) return evidence > IMPACT_EV ? 4 : 6;
        if (fabs((double)theta_before) >= (double)ALPHA_IMPACT && evidence > IMPACT_EV) return 5;
        return 3;
    } else {
        const int side = before - 1;
        hc_real T_f, margin, sT, acc;
        if (s->gcount < GN) return 3;
        T_f = s->gsum / (hc_real)GN;
        margin = G_FACTOR * s->gabs;
        margin = margin > G_MAX ? G_MAX : (margin < G_MIN ? G_MIN : margin);
        sT = side > 0 ? T_f : -T_f;
        if (sT >= 0) return 3;
        if (sT < -margin) return 1;
        acc = s->theta_acc;
        return (G_THETA > 0 && (side > 0 ? acc : -acc) < -G_THETA) ? 2 : 3;
    }
}

int hybridcert_observer_run_switches(int initial_mode, long long n, const double *T_m_ref_N_m,
                                     const double *T_m_N_m, const double *omega_m_rad_s,
                                     const double *omega_w_rad_s, const double *p_FW_Pa, signed char *mode,
                                     double *T_hs_N_m, double *theta_b_rad, double *residual_contact,
                                     double *residual_traverse, double *T_hs_band_N_m, double *T_hs_std_N_m,
                                     double *x_hat, signed char *switch_mechanism, double *J_m_hat_kg_m2);

int hybridcert_observer_run_switches(int initial_mode, long long n, const double *T_m_ref_N_m,
                                     const double *T_m_N_m, const double *omega_m_rad_s,
                                     const double *omega_w_rad_s, const double *p_FW_Pa, signed char *mode,
                                     double *T_hs_N_m, double *theta_b_rad, double *residual_contact,
                                     double *residual_traverse, double *T_hs_band_N_m, double *T_hs_std_N_m,
                                     double *x_hat, signed char *switch_mechanism, double *J_m_hat_kg_m2)
{
    hybridcert_observer_state s;
    hybridcert_observer_estimate e;
    long long k;
    int j, start_mode = initial_mode;
#ifndef HYBRIDCERT_MOTOR_INERTIA
    (void)J_m_hat_kg_m2; /* no motor_inertia: the caller's NaN stay */
#endif
    hybridcert_observer_init(&s, initial_mode);
    if (n > 0) {
        start(&s, (hc_real)T_m_N_m[0], (hc_real)omega_m_rad_s[0], (hc_real)omega_w_rad_s[0]);
        start_mode = s.mode; /* the step starts no more: the mode the first sample is decided from */
    }
    for (k = 0; k < n; ++k) {
        const int before = s.mode;
        const hc_real theta_before = s.theta_b, ev1 = s.ev1, ev2 = s.ev2;
        hybridcert_observer_step(&s, (hc_real)T_m_ref_N_m[k], (hc_real)T_m_N_m[k], (hc_real)omega_m_rad_s[k],
                                 (hc_real)omega_w_rad_s[k], (hc_real)p_FW_Pa[k], &e);
        mode[k] = (signed char)e.mode;
        T_hs_N_m[k] = e.T_hs_N_m;
        theta_b_rad[k] = e.theta_b_rad;
        residual_contact[k] = e.residual_contact;
        residual_traverse[k] = e.residual_traverse;
        T_hs_band_N_m[k] = e.T_hs_band_N_m;
        T_hs_std_N_m[k] = e.T_hs_std_N_m;
        if (x_hat != NULL) {
            double *row = x_hat + k * HYBRIDCERT_NX;
            for (j = 0; j < HYBRIDCERT_NX; ++j) row[j] = e.x_hat[j];
        }
#ifdef HYBRIDCERT_MOTOR_INERTIA
        J_m_hat_kg_m2[k] = e.J_m_hat_kg_m2;
#endif
        switch_mechanism[k] = s.mode == before ? 0 : hc_switch_mechanism(&s, before, theta_before, ev1, ev2,
                                                                           e.residual_contact,
                                                                           e.residual_traverse);
    }
    return start_mode;
}
"""
"""C99 source of ``hybridcert_observer_run_switches`` (appended to the generated step and batch loop by
:func:`engine_source`)."""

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
    """The C engine of one packed observer as one translation unit: header, step, batch loop, switch loop.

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
             batch_source().replace(_INCLUDE, inlined), SWITCHES_SOURCE)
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
    switches = getattr(lib, SWITCHES_FUNCTION)
    switches.restype = ctypes.c_int
    switches.argtypes = [ctypes.c_int, ctypes.c_longlong, *([ctypes.c_void_p] * 15)]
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
        entry is compiled again, once, first); or the code generator cannot generate this observer.
    """
    reason = unavailable_reason()
    if reason is not None:
        raise CEngineError(f"the C engine is unavailable: {reason}")
    compiler = find_compiler()
    assert compiler is not None
    t0 = time.perf_counter()
    try:
        source = engine_source(packed)
    except ValueError as exc:  # a gain file the generated step does not run (codegen says what)
        raise CEngineError(f"the C engine is unavailable: {' '.join(str(exc).split())}") from None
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


def choose_engine(gains: GainDocument | PackedObserver, engine: str, options: ObserverOptions | None = None, *,
                  directory: Path | None = None) -> tuple[CObserverEngine | None, str | None]:
    """``--engine`` resolved for one gain file: the C engine built (from the cache when it is there), or numpy.

    Parameters
    ----------
    gains : GainDocument or PackedObserver
        What the engine runs.
    engine : str
        One of :data:`ENGINES`: ``numpy``, ``c`` or ``auto`` (C where it can be built, else numpy).
    options : ObserverOptions, optional
        Runtime settings (as :class:`CObserverEngine`).
    directory : pathlib.Path, optional
        The cache folder of the compiled library; default :func:`cache_dir`.

    Returns
    -------
    (CObserverEngine or None, str or None)
        The C engine, or None for numpy; and for ``auto`` without a C engine the words that say why
        (``numpy (the C engine is unavailable: ...)``), else None.

    Raises
    ------
    CEngineError
        ``engine="c"`` and the C engine cannot be built or loaded here.
    ValueError
        ``engine`` is not one of :data:`ENGINES`.
    """
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r} (known: {', '.join(ENGINES)})")
    if engine == "numpy":
        return None, None
    try:
        return CObserverEngine(gains, options, directory=directory), None
    except CEngineError as err:
        if engine == "c":
            raise
        return None, f"numpy ({err})"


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
        self.switch_events: list[dict[str, object]] = []
        """The last run's identified switches: ``sample``, ``from``, ``to``, ``mechanism`` (as numpy's)."""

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
            ``residual_contact``, ``residual_traverse``, ``held`` (bool), ``x_hat`` (N, n_x, physical units),
            ``T_hs_band_N_m``, ``T_hs_std_N_m`` and ``J_m_hat_kg_m2`` (the motor inertia the estimators run; NaN
            without the gain file's ``motor_inertia``). The identified switches are in :attr:`switch_events`
            afterwards.
        """
        if mode is not None and mode not in MODE_LABELS:
            raise ValueError(f"unknown mode {mode!r} (known: {', '.join(MODE_LABELS)})")
        inputs = [np.ascontiguousarray(columns[name], dtype=np.float64).reshape(-1) for name in SIGNALS]
        n = inputs[0].size
        if any(column.size != n for column in inputs):
            raise ValueError(f"the columns {', '.join(SIGNALS)} differ in length")
        missing = [~np.isfinite(column) for column in inputs]
        held = np.logical_or.reduce(missing)
        # the log's own arrays, unless a signal has a missing sample: that one is held (a copy)
        inputs = [hold_last_valid(column[:, None])[:, 0] if gaps.any() else column
                  for column, gaps in zip(inputs, missing, strict=True)]
        codes = np.empty(n, dtype=np.int8)
        outputs = [np.empty(n) for _ in range(6)]  # T_hs^, theta_b^, residual_contact, residual_traverse, band, std
        x_hat = np.empty((n, self.packed.n_x))
        mechanisms = np.empty(n, dtype=np.int8)
        J_m = np.full(n, np.nan)  # written by the step of a gain file with motor_inertia (else NaN, as numpy's)
        initial = -1 if mode is None else MODE_LABELS.index(mode)
        start = getattr(self._lib, SWITCHES_FUNCTION)(initial, n, *map(_pointer, inputs), _pointer(codes),
                                                      *map(_pointer, outputs), _pointer(x_hat), _pointer(mechanisms),
                                                      _pointer(J_m))
        self.switch_events = switch_events(codes, mechanisms, start)
        return {"t_s": np.asarray(columns["t_s"], dtype=np.float64), "mode_hat": _MODE_OBJECTS[codes],
                "T_hs_hat_N_m": outputs[0], "theta_b_hat_rad": outputs[1], "residual_contact": outputs[2],
                "residual_traverse": outputs[3], "held": held, "x_hat": x_hat, "T_hs_band_N_m": outputs[4],
                "T_hs_std_N_m": outputs[5], "J_m_hat_kg_m2": J_m}


def switch_events(modes: np.ndarray, mechanisms: np.ndarray, start: int) -> list[dict[str, object]]:
    """The identified switches of a run, from its mode codes and the switch loop's mechanism codes.

    Parameters
    ----------
    modes : (N,) int8 array
        The mode at each sample (indices into ``MODE_LABELS``).
    mechanisms : (N,) int8 array
        The mechanism of the switch at each sample (indices into :data:`SWITCH_MECHANISMS`; 0: none).
    start : int
        The mode the first sample is decided from.

    Returns
    -------
    list of dict
        ``{"sample": k, "from": label, "to": label, "mechanism": name}`` per switch, in order.
    """
    events: list[dict[str, object]] = []
    for k in np.flatnonzero(mechanisms).tolist():
        before = int(modes[k - 1]) if k > 0 else start
        events.append({"sample": k, "from": MODE_LABELS[before], "to": MODE_LABELS[int(modes[k])],
                       "mechanism": SWITCH_MECHANISMS[int(mechanisms[k])]})
    return events
