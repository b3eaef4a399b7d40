"""The hybrid automaton of the backlash (paper §III; docs/design.md §3) as data that later stages read.

Modes are named as in the paper's §III: q1 ``negative_contact``, q2 ``traverse``, q3 ``positive_contact``
(the paper's Fig. 12 text swaps q1 and q3; we always print the words). Edges q1 <-> q2 <-> q3 only.

A guard fires when ``direction * (signal - threshold_alpha * alpha) > 0`` becomes true, where ``alpha`` is the
backlash half gap. Every mode's invariant is "none of my guards fires".
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class Mode(IntEnum):
    """Discrete state of the backlash; the value is the paper's index q_i."""

    NEGATIVE_CONTACT = 1
    TRAVERSE = 2
    POSITIVE_CONTACT = 3

    @property
    def label(self) -> str:
        """The engineer's name, e.g. ``positive_contact``."""
        return self.name.lower()

    @property
    def q(self) -> str:
        return f"q{self.value}"


MODES: tuple[Mode, ...] = (Mode.NEGATIVE_CONTACT, Mode.TRAVERSE, Mode.POSITIVE_CONTACT)


@dataclass(frozen=True)
class Guard:
    """Fires when ``direction * (signal - threshold_alpha * alpha) > 0``."""

    signal: str  # "T_hs" or "theta_b"
    direction: int  # +1: signal rises above threshold; -1: falls below
    threshold_alpha: float  # threshold as a multiple of the backlash half gap alpha

    def describe(self) -> str:
        rel = ">" if self.direction > 0 else "<"
        thr = {0.0: "0", 1.0: "+alpha", -1.0: "-alpha"}.get(self.threshold_alpha, f"{self.threshold_alpha}*alpha")
        return f"{self.signal} {rel} {thr}"

    def value(self, signal_value: float, alpha_rad: float) -> float:
        return self.direction * (signal_value - self.threshold_alpha * alpha_rad)


@dataclass(frozen=True)
class Edge:
    source: Mode
    target: Mode
    guard: Guard
    reset: tuple[tuple[str, str], ...]  # (state, new value) in words, e.g. ("theta_b", "+alpha")

    def describe(self) -> str:
        resets = ", ".join(f"{s} := {v}" for s, v in self.reset)
        return f"{self.source.label} -> {self.target.label} when {self.guard.describe()}; reset {resets}"


@dataclass(frozen=True)
class ModeSpec:
    mode: Mode
    invariant: str
    description: str


MODE_SPECS: dict[Mode, ModeSpec] = {
    Mode.NEGATIVE_CONTACT: ModeSpec(
        Mode.NEGATIVE_CONTACT,
        "theta_b = -alpha and T_hs <= 0",
        "gears in contact on the braking (regenerative) flank; the shaft transmits negative torque",
    ),
    Mode.TRAVERSE: ModeSpec(
        Mode.TRAVERSE,
        "|theta_b| < alpha and T_hs = 0",
        "gears apart inside the backlash gap; no torque is transmitted",
    ),
    Mode.POSITIVE_CONTACT: ModeSpec(
        Mode.POSITIVE_CONTACT,
        "theta_b = +alpha and T_hs >= 0",
        "gears in contact on the driving flank; the shaft transmits positive torque",
    ),
}

_CONTACT_SHAFT_LAW = "k*(theta_d - theta_b) + c*(omega_m/i - omega_w)"

EDGES: tuple[Edge, ...] = (
    Edge(Mode.POSITIVE_CONTACT, Mode.TRAVERSE, Guard("T_hs", -1, 0.0), (("T_hs", "0"),)),
    Edge(Mode.NEGATIVE_CONTACT, Mode.TRAVERSE, Guard("T_hs", +1, 0.0), (("T_hs", "0"),)),
    Edge(
        Mode.TRAVERSE,
        Mode.POSITIVE_CONTACT,
        Guard("theta_b", +1, 1.0),
        (("theta_b", "+alpha"), ("T_hs", _CONTACT_SHAFT_LAW)),
    ),
    Edge(
        Mode.TRAVERSE,
        Mode.NEGATIVE_CONTACT,
        Guard("theta_b", -1, -1.0),
        (("theta_b", "-alpha"), ("T_hs", _CONTACT_SHAFT_LAW)),
    ),
)


def outgoing_edges(mode: Mode) -> tuple[Edge, ...]:
    """The edges leaving ``mode``, in the fixed order used for guard vectors."""
    return tuple(e for e in EDGES if e.source == mode)


def contact_side(mode: Mode) -> int:
    """+1 in positive contact, -1 in negative contact, 0 in the traverse: theta_b = side * alpha in contact."""
    return {Mode.NEGATIVE_CONTACT: -1, Mode.TRAVERSE: 0, Mode.POSITIVE_CONTACT: +1}[mode]


def describe_automaton() -> dict[str, object]:
    """The automaton in words, for printing and for result files."""
    return {
        "modes": {
            s.mode.label: {"q": s.mode.q, "invariant": s.invariant, "description": s.description}
            for s in MODE_SPECS.values()
        },
        "edges": [e.describe() for e in EDGES],
    }
