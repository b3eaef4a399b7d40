"""hybridcert: certified hybrid-state observers for EV powertrains with gear backlash and flexible half-shafts.

The command-line program (:mod:`hybridcert.cli`) wires the packages ``models``, ``certificates``, ``synthesis`` and
``observer`` together (docs/design.md §1).
"""

from __future__ import annotations

from importlib import metadata

try:
    __version__ = metadata.version("hybridcert")
except metadata.PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
