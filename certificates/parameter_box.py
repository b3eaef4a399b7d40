"""The parameter box: the set of cars a gain file is meant to cover, and its per-mode vertex models (numpy).

The spec's ``uncertainty`` names parameters and their intervals, per parameter a fraction ``f`` of the nominal value
(``[p (1 - f), p (1 + f)]``) or an absolute ``[lower, upper]`` in the parameter's unit; the nominal value must lie
inside. :func:`resolve_box` turns it into intervals around the gain file's parameters.

**Coordinates in which the models are multilinear.** The continuous observer-coordinate matrices
(:mod:`hybridcert.certificates.closed_form`) are multilinear (of degree at most one in each coordinate) in

==========  ========================================================================================
``1/tau``   motor time constant (enters as ``1/tau``)
``1/J_m``   motor inertia
``b_m``     motor viscous friction
``1/eta``   gearbox efficiency
``k``       half-shaft stiffness
``c``       half-shaft damping
``1/J_w``   wheel inertia
``b_w``     wheel viscous friction
``m``       vehicle mass (the tyre's slip damping ``d_t = r^2 g m f q / n``)
``f``       front axle load fraction (``d_t`` and the tyre's relaxation ``g f q``)
``q``       the tyre's slope at free rolling ``B C D / sqrt(v0^2 + v_floor^2)`` (tyre B, C, D, slip-speed floor)
==========  ========================================================================================

Each coordinate is monotone in each of its parameters, and no two share a parameter, so the image of the box in
the parameters is the box in the coordinates (for ``q``, the interval from its value at the low corner of B, C, D
and the high slip-speed floor to the opposite corner). A multilinear map equals, everywhere in the box, its
multilinear interpolation ``sum_v w_v(theta) M_v`` of the vertex values, with the tensor-product weights
``w_v(theta) = prod_j (lambda_j or 1 - lambda_j) >= 0`` summing to 1: the continuous models of every car in the box
lie in the convex hull of the vertex models, exactly. Per mode only the coordinates the mode's matrices depend on,
with a positive width, make vertices (the traverse has no ``k``, ``c``, ``1/eta``; the constant-load model no
``m``, ``f``, ``q``): 2^d vertex models.

**The sampled models.** The runtime runs the ZOH models at the sample time ``T``, ``[A_d, B_d] = [I, 0] expm(X)``
with ``X = T [[A, B], [0, 0]]``, which is not multilinear. Each vertex model is the ZOH of the vertex's continuous
model, in the gain file's scaled coordinates (``S^-1 A_d S``, ``S^-1 B_d``; X is scaled the same way). What the
polytope leaves out is bounded by a proven remainder, entry by entry: for every car in the box,

.. math::

    \\Big| [A_d, B_d](\\theta) - \\sum_v w_v(\\theta) [A_{d,v}, B_{d,v}] \\Big|
    \\le R_{entry} = \\frac{1}{8} \\sum_j H_j, \\qquad
    H_j = 2 \\int_{s_1 + s_2 + s_3 = 1} e^{s_1 M} Y_j e^{s_2 M} Y_j e^{s_3 M}

(``remainder_A``, ``remainder_B``), with ``M`` the Metzler majorant of ``X`` over the box (the largest diagonal and
the largest ``|off-diagonal|`` entries over the vertices) and ``Y_j`` the largest ``|X_v+ - X_v-|`` over the box's
edges in coordinate j; ``H_j`` is the top-right block of the Van Loan exponential ``expm([[M, Y_j, 0], [0, M, Y_j],
[0, 0, M]])``. Proof: the tensor-product interpolation error telescopes, ``f - I_1...I_d f = sum_j I_1...I_(j-1) (f -
I_j f)``, each ``I_i`` a convex combination (non-expansive); along coordinate j the 1-D interpolation error of a
``C^2`` function is at most ``1/8`` of its largest second derivative in the normalised coordinate ``lambda_j``;
with ``X`` affine in ``lambda_j``, ``d^2/dlambda^2 e^X = 2 int_simplex e^(s1 X) Y e^(s2 X) Y e^(s3 X)``, ``Y =
dX/dlambda_j``; entry by entry ``|e^(sX)| <= e^(s M(X))`` for the Metzler majorant and ``M(X) <= M``, ``|Y| <=
Y_j`` because ``X`` and ``Y`` are multilinear (their entries and absolute values are largest at vertices). The
bound adds :data:`ROUNDING_ULPS` units of rounding per entry. The 2-norm bound ``remainder`` is the smaller of
``||R_entry||_2`` and ``e^mu* / 8 sum_j eps_j^2`` (``mu*`` the largest logarithmic norm of the vertex ``X``, ``eps_j``
the largest ``||X_v+ - X_v-||_2``, the same argument in norms). :func:`measured_nonaffinity` evaluates the left side
at random interior points: on the default box every entry is within its bound, and the bound within a factor of
about 7.5 of what 200 points show (the tests hold it).

Parameters that enter no per-mode matrix are in the box too, through the runtime constants they change: the
backlash half gap (the automaton's flank), the brake gain ``2 mu_pad pi r_p^2 r_eff`` (pad friction, piston and
effective radius: the input ``T_hb`` the runtime computes from ``p_FW``), and the load-rate offset ``d0`` (mass,
front axle fraction, tyre slope, drag and rolling resistance: it is multilinear and increasing in its coordinates,
so its range is its values at the low and high corners). Their ranges over the box are stored beside the
vertices. Any other parameter cannot be in the box (the gear ratio and the wheel radius enter the models
non-multilinearly; the rest are the plant's only).
"""

from __future__ import annotations

import functools
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hybridcert.base import HybridcertInputError
from hybridcert.certificates import bounds
from hybridcert.certificates.closed_form import (
    brake_gain,
    observer_mode_matrices,
    tyre_load_rate_offset,
)

MODE_LABELS: tuple[str, ...] = ("negative_contact", "traverse", "positive_contact")

VERTICES_ID = "parameter_box/vertices"
"""The check of the gain file's ``parameter_box`` section (rebuilt from the parameters and the box)."""
PARAMETERS_ID = "parameter_box/parameters"
"""The check that a given parameter set (``check --params``, the simulated plant of ``verify``) is in the box."""

VERTEX_RTOL = 1e-12
"""``check`` compares the stored vertex models, ranges and remainder with the rebuilt ones entry by entry to
``VERTEX_RTOL`` times the array's largest entry (the rebuild runs the same operations on the same doubles; the
margin is for another BLAS's rounding)."""

BOX_RTOL = 1e-12
"""A parameter counts as inside its interval up to this relative margin of the interval's ends (rounding of a
drawn value), and as equal to the nominal (not perturbed) within it."""

ROUNDING_ULPS = 64
"""The remainder also covers this many units of rounding of each sampled entry (``expm`` of the model at a point
of the box and of the vertices is computed in floating point: an exact 1 comes out as 1 - 5.6e-16)."""

REMAINDER_METHOD = ("proven: |[A_d, B_d](theta) - sum_v w_v(theta) [A_dv, B_dv]| <= sum_j H_j / 8 entry by entry "
                    "(remainder_A, remainder_B; H_j = 2 int_simplex e^(s1 M) Y_j e^(s2 M) Y_j e^(s3 M), M the Metzler "
                    "majorant of X = T [[S^-1 A S, S^-1 B], [0, 0]] over the vertices, Y_j its largest |change| along "
                    "an edge in coordinate j), plus 64 ulps of rounding; remainder: the 2-norm bound, the smaller of "
                    "||that||_2 and e^mu* / 8 sum_j eps_j^2 (certificates/parameter_box.py)")


def expm(A: np.ndarray) -> np.ndarray:
    """The exponential of the ZOHs and remainders here (a matrix or a stack): ``scipy.linalg.expm`` when scipy is
    loaded, else :func:`~hybridcert.certificates.bounds.expm` (numpy).

    A synthesis always has scipy loaded (python-control), so the models it writes, and the solutions of the LMIs
    built on them, are those of ``scipy.linalg.expm`` bit for bit. A check of a gain file (numpy only) rebuilds the
    same models with numpy's exponential: they agree to about 1e-16 of their largest entry, which the comparisons
    (``VERTEX_RTOL``, the motor inertia's ``MODEL_RTOL``: 1e-12) do not see.
    """
    if "scipy.linalg" in sys.modules:
        from scipy.linalg import expm as scipy_expm

        return scipy_expm(A)
    return bounds.expm(A)


class ParameterBoxError(HybridcertInputError):
    """A box that cannot be built: an unsupported parameter, an interval that misses the nominal value or leaves
    the parameter's valid range."""


@dataclass(frozen=True)
class SupportedParameter:
    """A parameter the box may hold: its coordinate (None: it enters no per-mode matrix) and valid range."""

    group: str
    key: str
    coordinate: str | None
    positive: bool  # must stay > 0 (else >= 0)
    at_most_one: bool = False

    @property
    def name(self) -> str:
        return f"{self.group}.{self.key}"


SUPPORTED: tuple[SupportedParameter, ...] = (
    SupportedParameter("motor", "time_constant_s", "1/tau", True),
    SupportedParameter("motor", "inertia_kg_m2", "1/J_m", True),
    SupportedParameter("motor", "viscous_friction_N_m_s_per_rad", "b_m", False),
    SupportedParameter("driveline", "efficiency", "1/eta", True, at_most_one=True),
    SupportedParameter("driveline", "backlash_half_gap_rad", None, False),
    SupportedParameter("driveline", "half_shaft_stiffness_N_m_per_rad", "k", True),
    SupportedParameter("driveline", "half_shaft_damping_N_m_s_per_rad", "c", False),
    SupportedParameter("wheel", "inertia_kg_m2", "1/J_w", True),
    SupportedParameter("wheel", "viscous_friction_N_m_s_per_rad", "b_w", False),
    SupportedParameter("vehicle", "mass_kg", "m", True),
    SupportedParameter("vehicle", "front_axle_load_fraction", "f", True, at_most_one=True),
    SupportedParameter("vehicle", "drag_coefficient", None, False),
    SupportedParameter("vehicle", "frontal_area_m2", None, False),
    SupportedParameter("vehicle", "rolling_resistance_coefficient", None, False),
    SupportedParameter("vehicle", "air_density_kg_per_m3", None, False),
    SupportedParameter("tyre", "B", "q", True),
    SupportedParameter("tyre", "C", "q", True),
    SupportedParameter("tyre", "D", "q", True),
    SupportedParameter("tyre", "slip_speed_floor_m_s", "q", True),
    SupportedParameter("brake", "pad_friction_coefficient", None, False),
    SupportedParameter("brake", "piston_radius_m", None, True),
    SupportedParameter("brake", "effective_radius_m", None, True),
)
"""Every parameter the box may hold, in the canonical order (the spec's, and the Monte Carlo's draws)."""

_BY_NAME = {p.name: p for p in SUPPORTED}

COORDINATES: tuple[str, ...] = ("1/tau", "1/J_m", "b_m", "1/eta", "k", "c", "1/J_w", "b_w", "m", "f", "q")
"""The multilinear coordinates, in the order of the vertex index bits."""

_INVERSE = {"1/tau", "1/J_m", "1/eta", "1/J_w"}
_TYRE_ONLY = {"m", "f", "q"}  # enter the matrices through the tyre load row only
_CONTACT_ONLY = {"k", "c", "1/eta"}  # enter the matrices through the shaft torque only
_DECREASING = {"tyre.slip_speed_floor_m_s"}  # q falls as the floor rises
_BRAKE = ("brake.pad_friction_coefficient", "brake.piston_radius_m", "brake.effective_radius_m")
_OFFSET = ("vehicle.mass_kg", "vehicle.front_axle_load_fraction", "vehicle.drag_coefficient",
           "vehicle.frontal_area_m2", "vehicle.rolling_resistance_coefficient", "vehicle.air_density_kg_per_m3",
           "tyre.B", "tyre.C", "tyre.D", "tyre.slip_speed_floor_m_s")  # d0 rises with each (floor: falls)


@dataclass(frozen=True)
class BoxInterval:
    """One parameter of the box: ``[lower, upper]`` around ``nominal`` (the given form: a fraction or None)."""

    name: str
    nominal: float
    lower: float
    upper: float
    fraction: float | None

    @property
    def group(self) -> str:
        return self.name.split(".", 1)[0]

    @property
    def key(self) -> str:
        return self.name.split(".", 1)[1]

    @property
    def center(self) -> float:
        return 0.5 * (self.lower + self.upper)

    @property
    def half_width(self) -> float:
        return 0.5 * (self.upper - self.lower)


def _plain_uncertainty(uncertainty: Any) -> dict[str, dict[str, Any]] | None:
    if uncertainty is None:
        return None
    if hasattr(uncertainty, "model_dump"):
        uncertainty = uncertainty.model_dump()
    if not isinstance(uncertainty, Mapping):
        raise ParameterBoxError("uncertainty: expected a mapping of parameter groups")
    return {str(g): dict(v) if isinstance(v, Mapping) else v for g, v in uncertainty.items()}


def resolve_box(parameters: Mapping[str, Any], uncertainty: Any, source: str = "spec") -> tuple[BoxInterval, ...]:
    """The box's intervals around ``parameters``, one per parameter of positive width, in :data:`SUPPORTED` order.

    Parameters
    ----------
    parameters : Mapping
        The nominal parameter mapping (YAML names; the gain file's ``parameters``).
    uncertainty : Mapping or pydantic model or None
        ``{group: {key: fraction or [lower, upper]}}`` (the spec's ``uncertainty``); None: no box.
    source : str
        Named at the start of an error message.

    Returns
    -------
    tuple of BoxInterval

    Raises
    ------
    ParameterBoxError
        One line naming ``uncertainty.<group>.<key>``: not a supported parameter, a malformed interval, an
        interval without the nominal value, or one that leaves the parameter's valid range.
    """
    plain = _plain_uncertainty(uncertainty)
    if plain is None:
        return ()
    out: dict[str, BoxInterval] = {}
    for group, keys in plain.items():
        if not isinstance(keys, Mapping):
            raise ParameterBoxError(f"{source}: uncertainty.{group}: expected a mapping of parameters")
        for key, given in keys.items():
            name = f"{group}.{key}"
            where = f"{source}: uncertainty.{name}"
            spec = _BY_NAME.get(name)
            if spec is None:
                raise ParameterBoxError(f"{where}: not a parameter the box supports (supported: "
                                        f"{', '.join(p.name for p in SUPPORTED)})")
            try:
                p = float(parameters[group][key])
            except (KeyError, TypeError, ValueError):
                raise ParameterBoxError(f"{where}: the parameters have no numeric {name}") from None
            fraction: float | None = None
            if isinstance(given, int | float) and not isinstance(given, bool):
                fraction = float(given)
                if not (math.isfinite(fraction) and 0 <= fraction < 1):
                    raise ParameterBoxError(f"{where}: a fraction must be in [0, 1) (got {given!r})")
                lower, upper = p * (1.0 - fraction), p * (1.0 + fraction)
            elif isinstance(given, list | tuple) and len(given) == 2 and all(
                    isinstance(v, int | float) and not isinstance(v, bool) for v in given):
                lower, upper = float(given[0]), float(given[1])
                if not (math.isfinite(lower) and math.isfinite(upper) and lower <= upper):
                    raise ParameterBoxError(f"{where}: expected [lower, upper] with lower <= upper (got {given!r})")
                if not lower <= p <= upper:
                    raise ParameterBoxError(f"{where}: [{lower:.6g}, {upper:.6g}] does not contain the nominal "
                                            f"value {p:.6g}")
            else:
                raise ParameterBoxError(f"{where}: expected a fraction in [0, 1) or [lower, upper] (got {given!r})")
            if spec.positive and not lower > 0:
                raise ParameterBoxError(f"{where}: the box reaches {lower:.6g}; {name} must stay > 0")
            if not lower >= 0:
                raise ParameterBoxError(f"{where}: the box reaches {lower:.6g}; {name} must stay >= 0")
            if spec.at_most_one and upper > 1:
                raise ParameterBoxError(f"{where}: the box reaches {upper:.6g}; {name} must stay <= 1 (give "
                                        "[lower, upper])")
            if upper > lower:
                out[name] = BoxInterval(name, p, lower, upper, fraction)
    return tuple(out[p.name] for p in SUPPORTED if p.name in out)


# ---------------------------------------------------------------------------------------------------------------
# coordinates, vertices and the remainder


def _coordinate_members(box: Sequence[BoxInterval]) -> dict[str, list[BoxInterval]]:
    members: dict[str, list[BoxInterval]] = {}
    for b in box:
        coord = _BY_NAME[b.name].coordinate
        if coord is not None:
            members.setdefault(coord, []).append(b)
    return members


def mode_coordinates(box: Sequence[BoxInterval], mode: str, tyre_speed_m_s: float | None) -> tuple[str, ...]:
    """The coordinates of positive width that ``mode``'s matrices depend on, in :data:`COORDINATES` order."""
    members = _coordinate_members(box)
    out = []
    for c in COORDINATES:
        if c not in members or (c in _TYRE_ONLY and tyre_speed_m_s is None) or \
                (c in _CONTACT_ONLY and mode == "traverse"):
            continue
        out.append(c)
    return tuple(out)


def _corner_value(b: BoxInterval, coordinate_high: bool, coordinate: str) -> float:
    """The parameter's end at which its coordinate is at its high (or low) end."""
    increasing = not (coordinate in _INVERSE or b.name in _DECREASING)
    return b.upper if coordinate_high == increasing else b.lower


def _with(parameters: Mapping[str, Any], values: Mapping[str, float]) -> dict[str, dict[str, Any]]:
    out = {g: dict(v) for g, v in parameters.items() if isinstance(v, Mapping)}
    for name, value in values.items():
        group, key = name.split(".", 1)
        out[group][key] = value
    return out


def coordinate_value(parameters: Mapping[str, Any], coordinate: str, tyre_speed_m_s: float | None) -> float:
    """The value of one coordinate for a parameter mapping."""
    m, d, w, v, t = (parameters[g] for g in ("motor", "driveline", "wheel", "vehicle", "tyre"))
    if coordinate == "q":
        v0 = tyre_speed_m_s if tyre_speed_m_s is not None else 0.0
        return float(t["B"] * t["C"] * t["D"] / math.sqrt(v0**2 + t["slip_speed_floor_m_s"] ** 2))
    value = {"1/tau": 1.0 / m["time_constant_s"], "1/J_m": 1.0 / m["inertia_kg_m2"],
             "b_m": m["viscous_friction_N_m_s_per_rad"], "1/eta": 1.0 / d["efficiency"],
             "k": d["half_shaft_stiffness_N_m_per_rad"], "c": d["half_shaft_damping_N_m_s_per_rad"],
             "1/J_w": 1.0 / w["inertia_kg_m2"], "b_w": w["viscous_friction_N_m_s_per_rad"], "m": v["mass_kg"],
             "f": v["front_axle_load_fraction"]}[coordinate]
    return float(value)


def parameters_at(parameters: Mapping[str, Any], box: Sequence[BoxInterval], coordinates: Sequence[str],
                  theta: Sequence[float], tyre_speed_m_s: float | None) -> dict[str, dict[str, Any]]:
    """A parameter mapping whose coordinates are ``theta`` (the others nominal). A coordinate of one parameter is
    inverted; the tyre slope ``q`` is set through ``tyre.B`` (the models depend on B, C, D and the floor through
    ``q`` only)."""
    members = _coordinate_members(box)
    values: dict[str, float] = {}
    for c, th in zip(coordinates, theta, strict=True):
        if c == "q":
            t = parameters["tyre"]
            v0 = tyre_speed_m_s if tyre_speed_m_s is not None else 0.0
            values["tyre.B"] = float(th) * math.sqrt(v0**2 + t["slip_speed_floor_m_s"] ** 2) / (t["C"] * t["D"])
            continue
        (b,) = members[c]
        values[b.name] = 1.0 / float(th) if c in _INVERSE else float(th)
    return _with(parameters, values)


def coordinate_ranges(parameters: Mapping[str, Any], box: Sequence[BoxInterval], tyre_speed_m_s: float | None
                      ) -> dict[str, tuple[float, float]]:
    """``{coordinate: (low, high)}`` over the box: each coordinate at the corners of its parameters."""
    out = {}
    for c, bs in _coordinate_members(box).items():
        lo = coordinate_value(_with(parameters, {b.name: _corner_value(b, False, c) for b in bs}), c, tyre_speed_m_s)
        hi = coordinate_value(_with(parameters, {b.name: _corner_value(b, True, c) for b in bs}), c, tyre_speed_m_s)
        out[c] = (lo, hi)
    return {c: out[c] for c in COORDINATES if c in out}


def vertex_parameters(parameters: Mapping[str, Any], box: Sequence[BoxInterval], coordinates: Sequence[str]
                      ) -> list[dict[str, dict[str, Any]]]:
    """The parameter mapping of every vertex (a corner of the parameter box), vertex ``v`` with coordinate ``j``
    at its high end when bit ``j`` of ``v`` is set."""
    members = _coordinate_members(box)
    out = []
    for v in range(2 ** len(coordinates)):
        values = {b.name: _corner_value(b, bool(v >> j & 1), c) for j, c in enumerate(coordinates)
                  for b in members[c]}
        out.append(_with(parameters, values))
    return out


def _scaling_vector(scaling: Any, n: int) -> np.ndarray:
    if hasattr(scaling, "states"):
        scaling = scaling.states
    if isinstance(scaling, Mapping):
        s = np.array(list(scaling.values()), dtype=float)
    else:
        s = np.asarray(scaling, dtype=float).reshape(-1)
    if s.shape != (n,) or not np.all(s > 0):
        raise ValueError(f"scaling: expected {n} positive state scales in the observer's state order")
    return s


def _augmented(A: np.ndarray, B: np.ndarray, s: np.ndarray, T: float) -> np.ndarray:
    """``T [[S^-1 A S, S^-1 B], [0, 0]]``."""
    n, m = B.shape
    X = np.zeros((n + m, n + m))
    X[:n, :n] = A * s[None, :] / s[:, None]
    X[:n, n:] = B / s[:, None]
    return T * X


def zoh_scaled(A: np.ndarray, B: np.ndarray, scaling: np.ndarray, sample_time_s: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """The ZOH ``(S^-1 A_d S, S^-1 B_d)`` of a continuous ``(A, B)`` at ``sample_time_s`` in scaled coordinates."""
    (out,) = zoh_scaled_many([(A, B)], scaling, sample_time_s)
    return out


def zoh_scaled_many(models: Sequence[tuple[np.ndarray, np.ndarray]], scaling: np.ndarray, sample_time_s: float
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`zoh_scaled` of many models, by one :func:`expm` of their stack."""
    if not models:
        return []
    n = models[0][0].shape[0]
    E = expm(np.stack([_augmented(A, B, scaling, sample_time_s) for A, B in models]))
    return [(E[k, :n, :n].copy(), E[k, :n, n:].copy()) for k in range(len(models))]


@dataclass(frozen=True)
class ModeVertices:
    """One mode's vertex models in the scaled coordinates: ``vertices[v] = (A_v, B_v)`` (sampled), vertex ``v``
    with coordinate ``j`` high when bit ``j`` is set; ``nominal`` the same ZOH at the nominal parameters;
    ``remainder`` the 2-norm bound ``R`` and ``remainder_A``, ``remainder_B`` the entrywise bound of the module
    docstring; ``continuous`` the continuous vertex models (physical units)."""

    mode: str
    coordinates: tuple[str, ...]
    vertices: tuple[tuple[np.ndarray, np.ndarray], ...]
    nominal: tuple[np.ndarray, np.ndarray]
    remainder: float
    continuous: tuple[tuple[np.ndarray, np.ndarray], ...]
    remainder_A: np.ndarray
    remainder_B: np.ndarray

    def mismatches(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """``(Delta A_v, Delta B_v) = (A_v - A_nominal, B_v - B_nominal)`` per vertex (scaled, sampled)."""
        A0, B0 = self.nominal
        return tuple((A - A0, B - B0) for A, B in self.vertices)

    def interpolated(self, lam: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """``sum_v w_v(lambda) (A_v, B_v)`` with the tensor-product weights at ``lambda`` in ``[0, 1]^d``."""
        w = tensor_weights(lam)
        A = np.tensordot(w, np.stack([a for a, _ in self.vertices]), axes=1)
        B = np.tensordot(w, np.stack([b for _, b in self.vertices]), axes=1)
        return A, B


def tensor_weights(lam: Sequence[float]) -> np.ndarray:
    """The multilinear interpolation weights ``w_v = prod_j (lambda_j if bit j of v else 1 - lambda_j)``."""
    w = np.ones(1)
    for x in lam:  # bit j of v: the j-th coordinate, the lowest bit first
        w = np.concatenate([w * (1.0 - x), w * x])
    return w


def remainder_bounds(continuous: Sequence[tuple[np.ndarray, np.ndarray]], scaling: np.ndarray,
                     sample_time_s: float) -> tuple[float, np.ndarray]:
    """The remainder bounds of the module docstring from the continuous vertex models.

    Returns
    -------
    norm : float
        ``R``, the 2-norm bound: the smaller of ``e^mu* / 8 sum_j eps_j^2`` and ``||R_entry||_2``.
    entrywise : numpy.ndarray
        ``R_entry`` (n x (n + m)): ``|[A_d, B_d](theta) - sum_v w_v [A_dv, B_dv]| <= R_entry`` entry by entry,
        ``sum_j H_j / 8 + ROUNDING_ULPS eps max_v |[A_dv, B_dv]|``.
    """
    X = np.stack([_augmented(A, B, scaling, sample_time_s) for A, B in continuous])
    n = continuous[0][0].shape[0]
    d = len(X).bit_length() - 1
    if d == 0:
        return 0.0, np.zeros((n, X.shape[1]))
    size = X.shape[1]
    mu = float(np.max(np.linalg.eigvalsh(0.5 * (X + np.swapaxes(X, 1, 2)))[:, -1]))
    metzler = np.max(np.abs(X), axis=0)  # |off-diagonal| and the signed diagonal, largest over the vertices
    metzler[np.diag_indices(size)] = np.max(np.einsum("vii->vi", X), axis=0)
    index = np.arange(len(X))
    total = 0.0
    entry = np.zeros((size, size))
    for j in range(d):
        low = index[(index >> j & 1) == 0]
        step = X[low | 1 << j] - X[low]
        eps = float(np.max(np.linalg.svd(step, compute_uv=False)[:, 0]))
        total += eps * eps
        Y = np.max(np.abs(step), axis=0)
        Z = np.zeros((3 * size, 3 * size))  # Van Loan: top right = int_simplex e^(s1 M) Y e^(s2 M) Y e^(s3 M)
        for k in range(3):
            Z[k * size:(k + 1) * size, k * size:(k + 1) * size] = metzler
        Z[:size, size:2 * size] = Y
        Z[size:2 * size, 2 * size:] = Y
        entry += 2.0 * expm(Z)[:size, 2 * size:] / 8.0
    sampled = np.max(np.abs(expm(X)), axis=0)
    entry = entry[:n] + ROUNDING_ULPS * np.finfo(float).eps * sampled[:n]
    return float(min(math.exp(mu) * total / 8.0, np.linalg.norm(entry, 2))), entry


@dataclass(frozen=True)
class BoxModels:
    """The box and every mode's vertex models (:func:`vertex_models`)."""

    box: tuple[BoxInterval, ...]
    modes: dict[str, ModeVertices]
    coordinate_ranges: dict[str, tuple[float, float]]
    runtime_ranges: dict[str, tuple[float, float]]


def _runtime_ranges(parameters: Mapping[str, Any], box: Sequence[BoxInterval], tyre_speed_m_s: float | None
                    ) -> dict[str, tuple[float, float]]:
    """The ranges of the runtime constants the box changes (each monotone in its parameters)."""
    by = {b.name: b for b in box}

    def corners(names: Sequence[str], decreasing: set[str]) -> tuple[dict, dict]:
        lo = {n: (by[n].upper if n in decreasing else by[n].lower) for n in names if n in by}
        hi = {n: (by[n].lower if n in decreasing else by[n].upper) for n in names if n in by}
        return _with(parameters, lo), _with(parameters, hi)

    lo, hi = corners(_BRAKE, set())
    out = {"T_hb_N_m_per_Pa": (float(brake_gain(lo)), float(brake_gain(hi)))}
    lo, hi = corners(_OFFSET, _DECREASING)
    out["load_rate_offset_N_m_per_s"] = (tyre_load_rate_offset(lo, tyre_speed_m_s),
                                         tyre_load_rate_offset(hi, tyre_speed_m_s))
    gap = by.get("driveline.backlash_half_gap_rad")
    p = float(parameters["driveline"]["backlash_half_gap_rad"])
    out["backlash_half_gap_rad"] = (gap.lower, gap.upper) if gap is not None else (p, p)
    return out


def vertex_models(params_dict: Mapping[str, Any], spec_uncertainty: Any, scaling: Any, sample_time_s: float, *,
                  tyre_speed_m_s: float | None, source: str = "spec") -> BoxModels:
    """The box's vertex models per mode, in the gain file's scaled coordinates, with the remainder bound.

    Parameters
    ----------
    params_dict : Mapping
        The nominal parameters (YAML names).
    spec_uncertainty : Mapping or pydantic model or None
        The spec's ``uncertainty`` (:func:`resolve_box`).
    scaling : Mapping, Scaling or array
        The state scales ``S`` in the observer's state order (``scaling.states`` of a gain file).
    sample_time_s : float
        The observer's sample time [s].
    tyre_speed_m_s : float or None
        The tyre load model's linearisation speed (None: the constant-load model).
    source : str
        Named in error messages.

    Returns
    -------
    BoxModels
        ``modes[mode].vertices``: the list of ``(A_v, B_v)``; ``modes[mode].remainder``: ``R``;
        ``modes[mode].mismatches()``: ``(Delta A_v, Delta B_v)`` against the nominal model.
    """
    box = resolve_box(params_dict, spec_uncertainty, source)
    key = json.dumps([_plain_params(params_dict), [(b.name, b.lower, b.upper) for b in box],
                      _scaling_vector(scaling, 5).tolist(), float(sample_time_s), tyre_speed_m_s])
    modes = _vertex_models_cached(key)
    return BoxModels(box, modes, coordinate_ranges(params_dict, box, tyre_speed_m_s),
                     _runtime_ranges(params_dict, box, tyre_speed_m_s))


def _plain_params(params: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    return {g: {k: v for k, v in dict(vals).items()} for g, vals in params.items() if isinstance(vals, Mapping)}


@functools.lru_cache(maxsize=8)
def _vertex_models_cached(key: str) -> dict[str, ModeVertices]:
    """The vertex models of a (parameters, box, scaling, sample time, tyre speed) key: a pure function of it, kept
    so that repeated checks of one gain file (``verify``'s re-check, the tamper tests) rebuild them once."""
    params, intervals, s, T, v0 = json.loads(key)
    s = np.asarray(s, dtype=float)
    box = tuple(BoxInterval(n, float(params[n.split(".")[0]][n.split(".")[1]]), lo, hi, None)
                for n, lo, hi in intervals)
    nominal = observer_mode_matrices(params, v0)
    out: dict[str, ModeVertices] = {}
    cache: dict[tuple[str, ...], tuple] = {}
    for mode in MODE_LABELS:
        coords = mode_coordinates(box, mode, v0)
        shared = "contact" if mode != "traverse" else "traverse"
        if (shared, *coords) not in cache:
            continuous = []
            for p in vertex_parameters(params, box, coords):
                mm = observer_mode_matrices(p, v0)[mode]
                continuous.append((mm["A"], mm["B"]))
            sampled = zoh_scaled_many(continuous, s, T)
            n0 = nominal[mode]
            R, entry = remainder_bounds(continuous, s, T) if continuous else (0.0, None)
            cache[(shared, *coords)] = (tuple(sampled), zoh_scaled(n0["A"], n0["B"], s, T), R, entry,
                                        tuple(continuous))
        sampled, nom, R, entry, continuous = cache[(shared, *coords)]
        n = nom[0].shape[0]
        entry = np.zeros((n, n + nom[1].shape[1])) if entry is None else entry
        for M in (*(a for pair in sampled for a in pair), *nom, entry):
            M.setflags(write=False)
        out[mode] = ModeVertices(mode, coords, sampled, nom, R, continuous, entry[:, :n], entry[:, n:])
    return out


def measured_nonaffinity(params_dict: Mapping[str, Any], models: BoxModels, mode: str, scaling: Any,
                         sample_time_s: float, *, tyre_speed_m_s: float | None, points: int = 200,
                         seed: int = 0) -> tuple[float, np.ndarray]:
    """What the remainder bounds, measured: the largest ``||E||_2`` and the entrywise largest ``|E|`` of ``E =
    [A_d, B_d](theta) - sum_v w_v(theta) [A_dv, B_dv]`` over ``points`` interior points drawn uniformly in the
    coordinate box (``numpy.random.SeedSequence(seed)``)."""
    mv = models.modes[mode]
    n, m = mv.nominal[1].shape
    if not mv.coordinates:
        return 0.0, np.zeros((n, n + m))
    s = _scaling_vector(scaling, n)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    ranges = [models.coordinate_ranges[c] for c in mv.coordinates]
    worst, entry = 0.0, np.zeros((n, n + m))
    for _ in range(points):
        lam = rng.uniform(0.0, 1.0, len(ranges))
        theta = [lo + x * (hi - lo) for x, (lo, hi) in zip(lam, ranges, strict=True)]
        p = parameters_at(params_dict, models.box, mv.coordinates, theta, tyre_speed_m_s)
        mm = observer_mode_matrices(p, tyre_speed_m_s)[mode]
        A, B = zoh_scaled(mm["A"], mm["B"], s, sample_time_s)
        Ai, Bi = mv.interpolated(lam)
        E = np.hstack([A - Ai, B - Bi])
        worst = max(worst, float(np.linalg.norm(E, 2)))
        entry = np.maximum(entry, np.abs(E))
    return worst, entry


# ---------------------------------------------------------------------------------------------------------------
# the gain file's section and its check


BOX_NOTE = ("the parameter box the gain file is meant to cover: per mode the ZOH vertex models (A, B, scaled "
            "coordinates) of the box's corners in the coordinates where the continuous models are multilinear; "
            "every sampled model in the box is sum_v w_v (A_v, B_v) plus a remainder of 2-norm at most "
            "remainder[mode]; runtime_ranges: the runtime constants over the box")


def box_section(params_dict: Mapping[str, Any], spec_uncertainty: Any, scaling: Any, sample_time_s: float, *,
                tyre_speed_m_s: float | None, source: str = "spec", with_vertices: bool = False
                ) -> dict[str, Any] | None:
    """The gain file's ``parameter_box`` section as a plain mapping (None without a box); the vertex models and
    remainders only ``with_vertices`` (they cost a ZOH per vertex to build and to re-check)."""
    uncertainty = _plain_uncertainty(spec_uncertainty)
    if uncertainty is None:
        return None
    box = resolve_box(params_dict, uncertainty, source)
    head = {
        "note": BOX_NOTE,
        "uncertainty": {g: {k: list(v) if isinstance(v, list | tuple) else v for k, v in keys.items()}
                        for g, keys in uncertainty.items()},
        "box": {b.name: [b.lower, b.upper] for b in box},
        "coordinate_ranges": {c: list(r) for c, r in
                              coordinate_ranges(params_dict, box, tyre_speed_m_s).items()},
        "runtime_ranges": {k: list(r) for k, r in _runtime_ranges(params_dict, box, tyre_speed_m_s).items()},
        "remainder_method": REMAINDER_METHOD,
        "mode_coordinates": {m: list(mode_coordinates(box, m, tyre_speed_m_s)) for m in MODE_LABELS},
    }
    if not with_vertices:
        return head
    models = vertex_models(params_dict, uncertainty, scaling, sample_time_s, tyre_speed_m_s=tyre_speed_m_s,
                           source=source)
    return {
        **head,
        "A": {m: [a.tolist() for a, _ in v.vertices] for m, v in models.modes.items()},
        "B": {m: [b.tolist() for _, b in v.vertices] for m, v in models.modes.items()},
        "remainder": {m: v.remainder for m, v in models.modes.items()},
        "remainder_A": {m: v.remainder_A.tolist() for m, v in models.modes.items()},
        "remainder_B": {m: v.remainder_B.tolist() for m, v in models.modes.items()},
    }


def document_section(doc: Any, uncertainty: Any, source: str = "spec", with_vertices: bool = False
                     ) -> dict[str, Any] | None:
    """:func:`box_section` for a gain file: its parameters, state scaling, sample time and tyre speed (what
    synthesis stores and ``check`` rebuilds, by the same call)."""
    return box_section(doc.parameters.to_dict(), uncertainty, [doc.scaling.states[n] for n in doc.state_names],
                       doc.sample_time_s, tyre_speed_m_s=doc.spec.tyre_speed_m_s, source=source,
                       with_vertices=with_vertices)


def stored_box(doc: Any) -> tuple[BoxInterval, ...] | None:
    """The intervals of a gain file's ``parameter_box.box`` around its parameters (None: the file has no box)."""
    section = getattr(doc, "parameter_box", None)
    if section is None:
        return None
    params = doc.parameters.to_dict()
    out = []
    for name, (lower, upper) in section.box.items():
        group, _, key = name.partition(".")
        nominal = params.get(group, {}).get(key)
        out.append(BoxInterval(name, float("nan") if nominal is None else float(nominal), float(lower),
                               float(upper), None))
    return tuple(out)


def box_excursions(box: Sequence[BoxInterval], nominal: Mapping[str, Any], parameters: Mapping[str, Any],
                   rtol: float = BOX_RTOL) -> list[dict[str, Any]]:
    """Every parameter of ``parameters`` that differs from ``nominal``, with where it lies against the box.

    Returns
    -------
    list of dict
        ``{"name", "value", "nominal", "lower", "upper", "excursion", "inside"}`` with ``excursion = |value -
        center| / half_width`` (inside iff at most 1, to ``rtol``; ``inf`` for a parameter the box does not hold).
    """
    by = {b.name: b for b in box}
    out = []
    for group in sorted(set(nominal) | set(parameters)):
        a, b = nominal.get(group), parameters.get(group)
        if not isinstance(a, Mapping) or not isinstance(b, Mapping):
            continue
        for key in sorted(set(a) | set(b)):
            va, vb = a.get(key), b.get(key)
            if va == vb:
                continue
            name = f"{group}.{key}"
            numeric = all(isinstance(x, int | float) and not isinstance(x, bool) for x in (va, vb))
            if numeric and abs(float(vb) - float(va)) <= rtol * max(abs(float(va)), 1e-300):
                continue
            iv = by.get(name)
            if iv is None or not numeric:
                out.append({"name": name, "value": vb, "nominal": va, "lower": None, "upper": None,
                            "excursion": math.inf, "inside": False})
                continue
            slack = rtol * max(abs(iv.lower), abs(iv.upper))
            excursion = abs(float(vb) - iv.center) / iv.half_width if iv.half_width > 0 else math.inf
            out.append({"name": name, "value": float(vb), "nominal": float(va), "lower": iv.lower,
                        "upper": iv.upper, "excursion": excursion,
                        "inside": bool(iv.lower - slack <= float(vb) <= iv.upper + slack)})
    return out


def outside_text(excursions: Sequence[dict[str, Any]]) -> str:
    """``motor.inertia_kg_m2 = 0.0575 not in [0.045, 0.055]``, comma separated, for the parameters outside."""
    parts = []
    for e in excursions:
        if e["inside"]:
            continue
        if e["lower"] is None:
            parts.append(f"{e['name']} = {e['value']!r} (not in the box; the file's {e['nominal']!r})")
        else:
            parts.append(f"{e['name']} = {e['value']:.6g} not in [{e['lower']:.6g}, {e['upper']:.6g}]")
    return ", ".join(parts)


def _close(a: Any, b: Any, rtol: float = VERTEX_RTOL) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return False
    return bool(np.all(np.abs(a - b) <= rtol * max(float(np.max(np.abs(b), initial=0.0)), 1e-300)))


def _plain_differences(stored: Any, rebuilt: Any, path: str) -> list[str]:
    """Dotted paths where two plain mappings differ (numbers to :data:`VERTEX_RTOL`, text exactly)."""
    if isinstance(rebuilt, Mapping):
        if not isinstance(stored, Mapping) or set(stored) != set(rebuilt):
            return [path]
        return [d for k in rebuilt for d in _plain_differences(stored[k], rebuilt[k], f"{path}.{k}")]
    if isinstance(rebuilt, list | tuple):
        if not isinstance(stored, list | tuple) or len(stored) != len(rebuilt):
            return [path]
        return [d for j, (a, b) in enumerate(zip(stored, rebuilt, strict=True))
                for d in _plain_differences(a, b, f"{path}[{j}]")]
    if isinstance(rebuilt, int | float) and not isinstance(rebuilt, bool):
        ok = isinstance(stored, int | float) and not isinstance(stored, bool) and \
            abs(float(stored) - float(rebuilt)) <= VERTEX_RTOL * max(abs(float(rebuilt)), 1e-300)
        return [] if ok else [path]
    return [] if stored == rebuilt else [path]


def section_differences(section: Any, models: BoxModels) -> list[str]:
    """Where a stored ``parameter_box`` (the typed record) differs from the rebuilt :class:`BoxModels`: dotted
    paths, vertex matrices by index (to :data:`VERTEX_RTOL` of each matrix's largest entry)."""
    out = []
    rebuilt_ranges = {"box": {b.name: (b.lower, b.upper) for b in models.box},
                      "coordinate_ranges": models.coordinate_ranges, "runtime_ranges": models.runtime_ranges}
    for key, want in rebuilt_ranges.items():
        mine = getattr(section, key)
        if list(mine) != list(want):
            out.append(f"parameter_box.{key} (the entries {', '.join(mine) or 'none'} against "
                       f"{', '.join(want) or 'none'})")
            continue
        out += [f"parameter_box.{key}.{name}" for name in want if not _close(mine[name], want[name])]
    for label, mv in models.modes.items():
        if list(section.mode_coordinates.get(label, ())) != list(mv.coordinates):
            out.append(f"parameter_box.mode_coordinates.{label}")
            continue
        for key, index in (("A", 0), ("B", 1)):
            mine = getattr(section, key).get(label, ())
            if len(mine) != len(mv.vertices):
                out.append(f"parameter_box.{key}.{label} (length)")
                continue
            stored = np.stack(mine)
            want = np.stack([pair[index] for pair in mv.vertices])
            if stored.shape != want.shape:
                out.append(f"parameter_box.{key}.{label} (shape)")
                continue
            scale = np.maximum(np.max(np.abs(want), axis=(1, 2)), 1e-300)
            bad = np.flatnonzero(np.any(np.abs(stored - want) > VERTEX_RTOL * scale[:, None, None], axis=(1, 2)))
            out += [f"parameter_box.{key}.{label}[{int(v)}]" for v in bad]
        if not _close(section.remainder.get(label, math.nan), mv.remainder):
            out.append(f"parameter_box.remainder.{label}")
        for key, want in (("remainder_A", mv.remainder_A), ("remainder_B", mv.remainder_B)):
            mine = getattr(section, key).get(label)
            if mine is None or not _close(mine, want):
                out.append(f"parameter_box.{key}.{label}")
    return out


def check_parameter_box(doc: Any, parameters: Mapping[str, Any] | None = None) -> list[Any]:
    """``parameter_box/vertices``: the stored box, vertex models, remainders and ranges equal those rebuilt from
    the file's parameters, spec (tyre speed, sample time, scaling) and the stored ``uncertainty``; with
    ``parameters`` also ``parameter_box/parameters``: every parameter in which they differ from the file's is
    inside the box (lhs: the largest excursion ``|p - center| / half-width``, rhs 1).

    Parameters
    ----------
    doc : GainDocument
        The gain file.
    parameters : Mapping, optional
        Another parameter set (``check --params``, the plant ``verify`` simulates).

    Returns
    -------
    list of CheckResult
    """
    from hybridcert.certificates.check import CheckResult

    section = doc.parameter_box
    what = "the parameter box's vertex models, remainders and ranges"
    if section is None:
        out = [CheckResult(VERTICES_ID, "model_consistency", "discrete", None, 0.0, 0.0, True, None,
                           "no parameter box: the gain file covers its own parameters only")]
    else:
        try:
            if section.has_vertices:
                models = vertex_models(doc.parameters.to_dict(), section.uncertainty,
                                       [doc.scaling.states[n] for n in doc.state_names], doc.sample_time_s,
                                       tyre_speed_m_s=doc.spec.tyre_speed_m_s, source="parameter_box")
                diffs = section_differences(section, models)
            else:  # the box without its vertex data: its intervals, coordinates and ranges
                what = "the parameter box's intervals, coordinates and ranges"
                rebuilt = document_section(doc, section.uncertainty, "parameter_box") or {}
                diffs = _plain_differences(section.to_dict(), rebuilt, "parameter_box")
            note = (f"{what}: equal to those rebuilt from the parameters and the box" if not diffs else
                    f"{what}: differ from those rebuilt from the parameters and the box at " + ", ".join(diffs[:5])
                    + (f" and {len(diffs) - 5} more" if len(diffs) > 5 else ""))
            out = [CheckResult(VERTICES_ID, "model_consistency", "discrete", None, float(len(diffs)), 0.0, not diffs,
                               None, note)]
        except (ParameterBoxError, KeyError, TypeError, ValueError) as err:
            out = [CheckResult(VERTICES_ID, "model_consistency", "discrete", None, math.inf, 0.0, False, None,
                               f"{what}: cannot be rebuilt: {err}")]
    if parameters is not None:
        box = stored_box(doc) or ()
        excursions = box_excursions(box, doc.parameters.to_dict(), parameters)
        worst = max((e["excursion"] for e in excursions), default=0.0)
        inside = all(e["inside"] for e in excursions)
        n_in = sum(1 for e in excursions if e["inside"])
        note = (f"the given parameters are inside the gain file's parameter box ({n_in} differ from the file's, "
                f"each within its interval)" if inside else
                f"the given parameters are outside the certified box: {outside_text(excursions)}")
        out.append(CheckResult(PARAMETERS_ID, "model_consistency", "both", None, float(worst), 1.0, inside, None, note))
    return out
