"""Native code for CasADi Functions: C code generation, one shared library per source, cached on disk.

:func:`native_functions` takes a list of CasADi Functions, generates their C code into one translation unit
(``casadi.CodeGenerator``), compiles it with the system C compiler into a shared library and loads every function
back with ``casadi.external``. The library is cached: its file name is the SHA-256 of the generated source, the
compiler command and flags and the CasADi version, so a second build of the same functions (in this process or any
other) loads the library without compiling. A process that compiles writes to a temporary file in the cache folder
and renames it into place (``os.replace``), so a concurrent process never loads a half-written library.

Results are IEEE: the flags are ``-O2 -fPIC -shared -ffp-contract=off`` (no ``-ffast-math``, no fused
multiply-add contraction), so the compiled functions evaluate the same operations, in the same order and with the
same libm, as CasADi's SX virtual machine; the two agree to rounding (tests check 1e-12).

If compilation is disabled (``HYBRIDCERT_COMPILE=0``), or the compiler is missing or fails, the caller gets the
functions unchanged (the SX virtual machine) and a :class:`NativeBuild` saying why; a failure also issues one
:class:`CompilationWarning` line. Nothing here raises because of the compiler.

Environment
-----------
``HYBRIDCERT_CACHE_DIR``
    Folder of the cached libraries; default ``$XDG_CACHE_HOME/hybridcert``, else ``~/.cache/hybridcert``.
``HYBRIDCERT_CC``
    The C compiler; default ``gcc``, else ``cc`` (whichever is found first on ``PATH``).
``HYBRIDCERT_COMPILE``
    ``0`` (or ``false``, ``no``, ``off``) disables compilation: the SX virtual machine is used, without warning.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import subprocess
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from hybridcert.base import (  # noqa: F401 - re-exported: the environment's names, as this module documents them
    CACHE_DIR_ENV,
    COMPILE_ENV,
    COMPILER_ENV,
    DEFAULT_COMPILERS,
    compilation_enabled,
    compile_shared_library,
    find_compiler,
)
from hybridcert.base import cache_root as cache_dir

COMPILE_FLAGS: tuple[str, ...] = ("-O2", "-fPIC", "-shared", "-ffp-contract=off")
"""IEEE-preserving optimisation: no -ffast-math (it would reorder sums and flush denormals), no FMA contraction."""
COMPILE_TIMEOUT_S = 300.0


class CompilationWarning(RuntimeWarning):
    """Native compilation was not possible; the (slower, equally exact) SX virtual machine is used instead."""


@dataclass(frozen=True)
class NativeBuild:
    """How a set of functions was made executable.

    ``backend`` is ``"native"`` (a compiled shared library) or ``"vm"`` (CasADi's SX virtual machine); ``reason``
    says why the virtual machine is used. ``compiled`` is true when this call ran the compiler (a cold cache), false
    when the library was loaded from the cache. Times in seconds: C code generation, compilation, loading.
    """

    backend: str
    reason: str = ""
    library: Path | None = None
    source_sha256: str = ""
    compiled: bool = False
    codegen_s: float = 0.0
    compile_s: float = 0.0
    load_s: float = 0.0


def generate_source(functions: Sequence[ca.Function], prefix: str, extra_source: str = "") -> str:
    """C source of ``functions`` in one translation unit (internal symbols prefixed with ``prefix``), followed by
    ``extra_source`` (hand-written C that may call the generated functions' exported entry points)."""
    cg = ca.CodeGenerator(f"{prefix}.c", {"with_header": False, "prefix": f"{prefix}_"})
    for f in functions:
        cg.add(f)
    return cg.dump() + ("\n/* hand-written */\n" + extra_source if extra_source else "")


def source_key(source: str, compiler: Sequence[str]) -> str:
    """The cache key of a library: SHA-256 of the C source, the compiler command and flags, the CasADi version."""
    text = "\0".join([source, shlex.join(compiler), *COMPILE_FLAGS, ca.__version__])
    return hashlib.sha256(text.encode()).hexdigest()


def library_path(source: str, name: str, directory: Path | None = None) -> Path | None:
    """Where :func:`native_functions` caches the library of ``source`` (None without a compiler)."""
    compiler = find_compiler()
    if compiler is None:
        return None
    return (directory if directory is not None else cache_dir()) / f"{name}_{source_key(source, compiler)[:24]}.so"


def _load(library: Path, names: Sequence[str]) -> dict[str, ca.Function]:
    importer = ca.Importer(str(library), "dll")
    return {name: ca.external(name, importer) for name in names}


def native_functions(
    functions: Sequence[ca.Function], *, name: str = "hybridcert", directory: Path | None = None,
    extra_source: str = "",
) -> tuple[dict[str, ca.Function], NativeBuild]:
    """The functions compiled to native code (from the on-disk cache when possible), by name.

    Parameters
    ----------
    functions
        CasADi Functions with distinct names. They are returned unchanged (the SX virtual machine) when
        compilation is disabled or fails.
    name
        Stem of the library's file name, ``{name}_{hash}.so``; also the prefix of its internal C symbols.
    directory
        The cache folder; default :func:`cache_dir`.
    extra_source
        C code appended to the generated source (part of the hash); call it through ``ctypes`` on
        ``NativeBuild.library``.

    Returns
    -------
    (dict, NativeBuild)
        The functions by name, and how they were built.
    """
    names = [f.name() for f in functions]
    if len(set(names)) != len(names):
        raise ValueError("native_functions: function names must be distinct")
    as_is = {f.name(): f for f in functions}
    if not compilation_enabled():
        return as_is, NativeBuild(backend="vm", reason=f"{COMPILE_ENV}={os.environ.get(COMPILE_ENV)}")

    t0 = time.perf_counter()
    source = generate_source(functions, name, extra_source)
    codegen_s = time.perf_counter() - t0
    compiler = find_compiler()
    if compiler is None:
        return _fallback(as_is, "no C compiler found (gcc, cc; set HYBRIDCERT_CC)", codegen_s)
    key = source_key(source, compiler)
    library = (directory if directory is not None else cache_dir()) / f"{name}_{key[:24]}.so"

    compiled = False
    compile_s = 0.0
    if not library.exists():
        t0 = time.perf_counter()
        try:
            compile_shared_library(compiler, COMPILE_FLAGS, source, library, COMPILE_TIMEOUT_S)
        except (OSError, subprocess.SubprocessError) as exc:
            return _fallback(as_is, f"compilation failed: {exc}", codegen_s)
        compiled = True
        compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        loaded = _load(library, names)
    except RuntimeError as exc:
        if compiled:
            return _fallback(as_is, f"cannot load {library}: {str(exc).splitlines()[0]}", codegen_s)
        # a damaged cache entry: compile it again, once
        try:
            t1 = time.perf_counter()
            compile_shared_library(compiler, COMPILE_FLAGS, source, library, COMPILE_TIMEOUT_S)
            compile_s = time.perf_counter() - t1
            compiled = True
            t0 = time.perf_counter()
            loaded = _load(library, names)
        except (OSError, subprocess.SubprocessError, RuntimeError) as exc2:
            return _fallback(as_is, f"cannot rebuild {library}: {str(exc2).splitlines()[0]}", codegen_s)
    load_s = time.perf_counter() - t0
    return loaded, NativeBuild(backend="native", library=library, source_sha256=key, compiled=compiled,
                               codegen_s=codegen_s, compile_s=compile_s, load_s=load_s)


def _fallback(as_is: dict[str, ca.Function], reason: str, codegen_s: float) -> tuple[dict, NativeBuild]:
    reason = " ".join(reason.split())  # one line
    warnings.warn(f"hybridcert: native compilation unavailable ({reason}); using the CasADi virtual machine",
                  CompilationWarning, stacklevel=3)
    return as_is, NativeBuild(backend="vm", reason=reason, codegen_s=codegen_s)
