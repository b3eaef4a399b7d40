"""hybridcert: certified hybrid-state observers for EV powertrains with gear backlash and flexible half-shafts.

The command-line program (:mod:`hybridcert.cli`) wires the packages ``models``, ``certificates``, ``synthesis`` and
``observer`` together (docs/design.md §1). The Python API (docs/python-api.md) is importable from here:

- :func:`load_params`, :func:`load_spec`, :func:`synthesize` (a frozen :class:`Design`), :func:`check`,
  :func:`verify`, :func:`report`, :class:`SynthesisError` (:mod:`hybridcert.api`);
- :class:`HybridStateObserver`, the numpy runtime observer (:mod:`hybridcert.observer.runtime`);
- the array-level design functions, on numpy arrays or a ``control.StateSpace``: :func:`pbh_observability`,
  :func:`max_decay_rate`, :func:`min_contraction`, and the certified bounds :func:`certified_rate_continuous`,
  :func:`certified_contraction_discrete`, :func:`detection_delay_bound`, :func:`dwell_time_certificate`.

Every name is imported on first use (a module-level ``__getattr__``), so ``import hybridcert`` loads neither
casadi, cvxpy nor matplotlib, nor any of the sub-packages; :func:`check` and :class:`HybridStateObserver` never
load casadi or cvxpy.
"""

from __future__ import annotations

import importlib
from importlib import metadata
from typing import TYPE_CHECKING, Any

try:
    __version__ = metadata.version("hybridcert")
except metadata.PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

_LAZY: dict[str, str] = {
    "load_params": "hybridcert.api",
    "load_spec": "hybridcert.api",
    "synthesize": "hybridcert.api",
    "check": "hybridcert.api",
    "verify": "hybridcert.api",
    "report": "hybridcert.api",
    "Design": "hybridcert.api",
    "SynthesisError": "hybridcert.synthesis.errors",
    "HybridStateObserver": "hybridcert.observer.runtime",
    "pbh_observability": "hybridcert.synthesis.structure",
    "max_decay_rate": "hybridcert.synthesis.lmi",
    "min_contraction": "hybridcert.synthesis.lmi",
    "certified_rate_continuous": "hybridcert.certificates.bounds",
    "certified_contraction_discrete": "hybridcert.certificates.bounds",
    "detection_delay_bound": "hybridcert.certificates.bounds",
    "dwell_time_certificate": "hybridcert.certificates.bounds",
}
"""Public name -> the module that defines it (imported on first access)."""

__all__ = [
    "Design",
    "HybridStateObserver",
    "SynthesisError",
    "__version__",
    "certified_contraction_discrete",
    "certified_rate_continuous",
    "check",
    "detection_delay_bound",
    "dwell_time_certificate",
    "load_params",
    "load_spec",
    "max_decay_rate",
    "min_contraction",
    "pbh_observability",
    "report",
    "synthesize",
    "verify",
]

if TYPE_CHECKING:
    from hybridcert.api import Design, check, load_params, load_spec, report, synthesize, verify
    from hybridcert.certificates.bounds import (
        certified_contraction_discrete,
        certified_rate_continuous,
        detection_delay_bound,
        dwell_time_certificate,
    )
    from hybridcert.observer.runtime import HybridStateObserver
    from hybridcert.synthesis.errors import SynthesisError
    from hybridcert.synthesis.lmi import max_decay_rate, min_contraction
    from hybridcert.synthesis.structure import pbh_observability


def __getattr__(name: str) -> Any:
    """Import a public name on first access (and keep it, so the import runs once)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'hybridcert' has no attribute '{name}'")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
