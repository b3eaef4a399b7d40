"""How the report writes numbers, durations, percentages and units (the figures, the tables and the terminal)."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_N_m_s_per_rad", "N m s/rad"),
    ("_N_m_per_rad", "N m/rad"),
    ("_N_m_per_s", "N m/s"),
    ("_kg_per_m3", "kg/m³"),
    ("_N_per_m", "N/m"),
    ("_kg_m2", "kg m²"),
    ("_per_s", "1/s"),
    ("_rad_s", "rad/s"),
    ("_m_s", "m/s"),
    ("_N_m", "N m"),
    ("_m2", "m²"),
    ("_rad", "rad"),
    ("_Pa", "Pa"),
    ("_kg", "kg"),
    ("_W", "W"),
    ("_s", "s"),
    ("_m", "m"),
)
"""Unit suffixes of the key names (docs/design.md §7), longest first; a key without one is dimensionless."""


def unit_of(key: str) -> str:
    """The unit a key name carries (``"omega_m_rad_s"`` -> ``"rad/s"``), ``"-"`` for a dimensionless key."""
    for suffix, unit in UNIT_SUFFIXES:
        if key.endswith(suffix) and len(key) > len(suffix):
            return unit
    return "-"


def fmt_number(value: Any, digits: int = 4) -> str:
    """A number with ``digits`` significant digits (``"-"`` for None, words for booleans, text as is)."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.{digits}g}"
    return str(value)


def fmt_ms(value: float | None) -> str:
    """A duration in seconds as ``"2.74 ms"``, or ``"1.854 s"`` from one second up (``"never"`` for None)."""
    if value is None:
        return "never"
    return f"{value:.4g} s" if abs(value) >= 1.0 else f"{1e3 * value:.3g} ms"


def fmt_percent(fraction: float | None) -> str:
    """A fraction as a percentage with 3 significant digits."""
    return "-" if fraction is None else f"{100 * fraction:.3g} %"


def slug(text: str) -> str:
    """``text`` as an HTML anchor: lower case, runs of other characters than letters and digits as one ``-``."""
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "section"


def flatten(mapping: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Nested mappings as ``(dotted.key, value)`` pairs, in order."""
    rows: list[tuple[str, Any]] = []
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            rows.extend(flatten(value, f"{name}."))
        else:
            rows.append((name, value))
    return rows


def fmt_value(value: Any) -> str:
    """A table cell: a float with 6 significant digits, a list as ``[a, b]``, anything else as :func:`fmt_number`."""
    if isinstance(value, list | tuple):
        return "[" + ", ".join(fmt_value(v) for v in value) + "]"
    return fmt_number(value, 6) if isinstance(value, float) else fmt_number(value)


def complex_text(z: complex) -> str:
    """A complex number as ``"-3.2"`` when it is real, else ``"-3.2 + 4.1j"`` (4 significant digits)."""
    re_, im = float(z.real), float(z.imag)
    if abs(im) <= 1e-12 * max(1.0, abs(re_)):
        return f"{re_:.4g}"
    return f"{re_:.4g} {'+' if im >= 0 else '-'} {abs(im):.4g}j"
