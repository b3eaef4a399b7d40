"""The forcing a plant inside the parameter box exerts on the error of the gain file's estimator (numpy only).

The estimator runs the gain file's (nominal) model, the ZOH ``A_d0, B_d0`` of ``A0, B0``; the plant runs its own,
``x' = A_th x + B_th u``, with its parameters ``th`` anywhere in the box. By variation of constants with ``A0``,
over one sample,

.. math::

    x_{k+1} = A_{d0} x_k + B_{d0} u_k + \\int_0^T e^{A_0 (T - t)} \\delta(t)\\, dt, \\qquad
    \\delta = (A_{th} - A_0) x + B_{th} u_{plant} - B_0 u_{observer}

(besides the load-rate residual, as for the nominal plant), so the estimation error gains the forcing
``int e^(A0 (T - t)) delta(t) dt`` on every sample. Bounding ``delta`` by the envelope's corner (``|A_th - A0| |x|``)
makes it large and wrong in kind: an inertia error acts through the shaft's and the wheel's acceleration, not
through the torques that balance each other in it. Written row by row with the plant's own accelerations (the
motor's and the wheel's equations are exact, linear, in both models), ``delta`` is a sum of five channels, each a
fixed direction times a scalar bounded by the box and the envelope:

============  ================================================  ==============================================
channel       scalar (bounded by its ``amplitude``)              direction (contact; the traverse has no T_hs)
============  ================================================  ==============================================
motor lag     ``(1/tau - 1/tau0) (T_m_ref - T_m)``               ``e_Tm``
motor         ``(1 - J_m/J_m0) w_m' + ((b_m0 - b_m) w_m +        ``e_wm + (c0 / i) e_hs``
              (n/(eta0 i) - n/(eta i)) T_hs) / J_m0``
wheel         ``(1 - J_w/J_w0) w_w' + ((b_w0 - b_w) w_w +        ``e_ww - c0 e_hs + d_t0 e_load``
              (T_hb_observer - T_hb)) / J_w0``
shaft         ``(k - k0) (w_m/i - w_w) + (c - c0) (w_m'/i - w_w')``  ``e_hs``
tyre          ``(d_t - d_t0) w_w' - (r_t - r_t0) T_load +        ``e_load``
              (d0 - d0_0)``
============  ================================================  ==============================================

(``w'`` the plant's accelerations; ``T_hb_observer = (g0 / g) T_hb`` with ``g`` the brake gain; ``d_t`` the
tyre's slip damping and ``r_t = d_t n / (m r^2)`` its relaxation; ``d0`` the load-rate offset). The shaft row of
the contact model is ``k`` times the twist rate plus ``c / i`` times the motor row less ``c`` times the wheel row,
so the motor's and the wheel's mismatches reach T_hs through ``c0``; the tyre row is ``d_t`` times the wheel row
less ``r_t T_load``, so the wheel's reaches T_load through ``d_t0``.

**The held inputs.** The runtime holds its inputs over a sample (``T_m_ref`` and the brake pressure at the sample's
start), the plant does not: the motor lag's scalar gains ``(T_m_ref(t) - T_m_ref[k]) / tau0``, at most
``T_m_ref_rate_N_m_per_s T / tau0``, and the wheel's ``g0 (p[k] - p(t)) / J_w0``, at most ``g0 p_FW_rate_Pa_per_s
T / J_w0`` (envelope keys; the brake torque's direction factor ``tanh(w_w / 0.5 rad/s)`` is taken as 1, the wheel
turning).

**The amplitudes.** Each coefficient (``1/tau``, ``J_m``, ``b_m``, ``n/(eta i)``, ``k``, ``c``, ``J_w``, ``b_w``,
the brake gain, ``d_t``, ``r_t``, ``d0``) is monotone in each parameter of the box, so its largest deviation from
the nominal value is at one of two corners, found by moving each parameter to the end that raises (or lowers) it;
:func:`coefficient_deviations`. The envelope gives the rest: ``T_m_lag_N_m`` (``|T_m_ref - T_m|``),
``motor_acceleration_rad_s2`` and ``wheel_acceleration_rad_s2`` (``|w_m'|``, ``|w_w'|``), the motor speed (the
wheel's is at most ``w_m / i`` plus the twist rate), the twist rate, ``T_hs``, ``T_load`` and ``T_hb``;
``w_m'/i - w_w'`` is at most ``|w_m'| / i + |w_w'|``.

**The windows.** Out of contact (observer in contact, plant in the gap), the plant's state with T_hs replaced by
the contact law's torque ``s`` obeys the contact model at ``th`` forced by ``-A_c(th) e_hs s``; with ``A0`` this is
``A_c0`` forced by ``-A_c0 e_hs s`` plus ``delta`` of the contact model at the plant's own state: the nominal window
forcing and the contact channels, whose amplitudes hold in the gap too (T_hs is 0 there, the twist rate is the
gap's opening speed, the accelerations the free motor's and wheel's). Into contact (observer in the traverse), the
same with the traverse model forced by ``g0 T_hs`` plus the contact channels' rows other than T_hs, which the
traverse channels carry with the same amplitudes. So the windows need no term of their own: the stays' parameter
term covers a window of any length, as their noise term does.

**Per sample.** Each channel is a window forcing of its direction (:func:`hybridcert.certificates.band.
window_forcing`: directions at the midpoints of :data:`PIECES` sub-intervals, plus a box for the variation inside
them) times its amplitude.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hybridcert.certificates.closed_form import brake_gain, tyre_load_rate_offset, tyre_slip_damping
from hybridcert.certificates.parameter_box import _with

CHANNELS: tuple[str, ...] = ("motor_lag", "motor", "wheel", "shaft", "tyre")
"""The channels of the parameter error's forcing (module docstring)."""
ENVELOPE_KEYS: tuple[str, ...] = ("T_m_lag_N_m", "motor_acceleration_rad_s2", "wheel_acceleration_rad_s2",
                                  "T_m_ref_rate_N_m_per_s", "p_FW_rate_Pa_per_s")
"""The envelope keys only the parameter error's forcing reads."""
PIECES = 4
"""Sub-intervals of a sample per channel direction (the band's window forcing)."""
DERIVATIVE_GRID = 64
"""Points on which the window forcing bounds its direction's variation inside a sub-interval."""
COEFFICIENTS: tuple[str, ...] = ("inv_tau", "J_m", "b_m", "shaft_ratio", "k", "c", "J_w", "b_w", "brake_gain",
                                 "slip_damping", "relaxation", "load_rate_offset")
"""The model coefficients the box moves (``shaft_ratio`` = ``n / (eta i)``)."""
RATIO_COEFFICIENTS = frozenset({"J_m", "J_w"})
"""Deviations as ``|1 - p / p0|`` (the inertias: their error scales the true acceleration)."""
INVERSE_RATIO_COEFFICIENTS = frozenset({"brake_gain"})
"""Deviations as ``|p0 / p - 1|`` (the brake gain: the observer's brake torque over the plant's, less 1)."""


def coefficients(parameters: Mapping[str, Any], tyre_speed_m_s: float | None) -> dict[str, float]:
    """The model coefficients :data:`COEFFICIENTS` of a parameter mapping (YAML names)."""
    m, d, w, v = (parameters[g] for g in ("motor", "driveline", "wheel", "vehicle"))
    n = d["half_shaft_count"]
    plain = {g: dict(vals) for g, vals in parameters.items() if isinstance(vals, Mapping)}
    if tyre_speed_m_s is None:
        d_t = relax = 0.0
    else:
        d_t = float(tyre_slip_damping(plain, tyre_speed_m_s))
        relax = d_t * n / (v["mass_kg"] * w["radius_m"] ** 2)
    return {
        "inv_tau": 1.0 / m["time_constant_s"], "J_m": float(m["inertia_kg_m2"]),
        "b_m": float(m["viscous_friction_N_m_s_per_rad"]), "shaft_ratio": n / (d["efficiency"] * d["gear_ratio"]),
        "k": float(d["half_shaft_stiffness_N_m_per_rad"]), "c": float(d["half_shaft_damping_N_m_s_per_rad"]),
        "J_w": float(w["inertia_kg_m2"]), "b_w": float(w["viscous_friction_N_m_s_per_rad"]),
        "brake_gain": float(brake_gain(plain)), "slip_damping": d_t, "relaxation": float(relax),
        "load_rate_offset": float(tyre_load_rate_offset(plain, tyre_speed_m_s)),
    }


def _deviation(name: str, value: float, nominal: float) -> float:
    if name in RATIO_COEFFICIENTS:
        return abs(1.0 - value / nominal)
    if name in INVERSE_RATIO_COEFFICIENTS:
        return abs(nominal / value - 1.0)
    return abs(value - nominal)


def coefficient_deviations(parameters: Mapping[str, Any], box: Sequence[Any], tyre_speed_m_s: float | None
                           ) -> dict[str, float]:
    """The largest deviation of each coefficient over the box (ratios for the inertias and the brake gain).

    Each coefficient is monotone in each parameter, so over the box it is largest at the corner that puts every
    parameter at the end that raises it and smallest at the opposite one; which end raises it is read from the
    parameter moved alone. Each deviation (``|p - p0|``, ``|1 - p / p0|`` or ``|p0 / p - 1|``) is convex in the
    coefficient, so over its range it is largest at one of the two corners."""
    nominal = coefficients(parameters, tyre_speed_m_s)
    raises: dict[str, dict[str, bool]] = {name: {} for name in COEFFICIENTS}
    for b in box:
        lo = coefficients(_with(parameters, {b.name: b.lower}), tyre_speed_m_s)
        hi = coefficients(_with(parameters, {b.name: b.upper}), tyre_speed_m_s)
        for name in COEFFICIENTS:
            raises[name][b.name] = hi[name] > lo[name]
    out = {}
    for name in COEFFICIENTS:
        up = {b.name: (b.upper if raises[name][b.name] else b.lower) for b in box}
        down = {b.name: (b.lower if raises[name][b.name] else b.upper) for b in box}
        values = [coefficients(_with(parameters, corner), tyre_speed_m_s)[name] for corner in (up, down)]
        out[name] = max(_deviation(name, v, nominal[name]) for v in values)
    return out


@dataclass(frozen=True)
class ChannelForcing:
    """The parameter error's forcing: per channel its amplitude [its row's unit per second] and its direction per
    mode (physical units, continuous time; None where a channel does not act in a mode)."""

    deviations: dict[str, float]
    amplitudes: dict[str, float]
    directions: dict[str, dict[str, np.ndarray | None]]  # mode -> channel -> (n,) physical


def channel_forcing(parameters: Mapping[str, Any], box: Sequence[Any], envelope: Mapping[str, float],
                    tyre_speed_m_s: float | None, state_names: Sequence[str], modes: Sequence[str],
                    sample_time_s: float) -> ChannelForcing:
    """The channels' amplitudes and directions of the module docstring for the box around ``parameters``."""
    dev = coefficient_deviations(parameters, box, tyre_speed_m_s)
    c0 = coefficients(parameters, tyre_speed_m_s)
    i = float(parameters["driveline"]["gear_ratio"])
    env = {k: float(v) for k, v in envelope.items()}
    a_m, a_w = env["motor_acceleration_rad_s2"], env["wheel_acceleration_rad_s2"]
    omega_w = env["omega_m_rad_s"] / i + env["twist_rate_rad_s"]
    T = float(sample_time_s)
    amplitudes = {
        "motor_lag": dev["inv_tau"] * env["T_m_lag_N_m"] + c0["inv_tau"] * env["T_m_ref_rate_N_m_per_s"] * T,
        "motor": dev["J_m"] * a_m + (dev["b_m"] * env["omega_m_rad_s"] + dev["shaft_ratio"] * env["T_hs_N_m"])
        / c0["J_m"],
        "wheel": dev["J_w"] * a_w + (dev["b_w"] * omega_w + dev["brake_gain"] * env["T_hb_N_m"]
                                     + c0["brake_gain"] * env["p_FW_rate_Pa_per_s"] * T) / c0["J_w"],
        "shaft": dev["k"] * env["twist_rate_rad_s"] + dev["c"] * (a_m / i + a_w),
        "tyre": dev["slip_damping"] * a_w + dev["relaxation"] * env["T_load_N_m"] + dev["load_rate_offset"],
    }
    ix = {name: state_names.index(name) for name in ("T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "T_hs_N_m",
                                                       "T_load_N_m")}
    n = len(state_names)

    def vec(**entries: float) -> np.ndarray:
        out = np.zeros(n)
        for key, value in entries.items():
            out[ix[key]] = value
        return out

    directions: dict[str, dict[str, np.ndarray | None]] = {}
    for mode in modes:
        contact = mode != "traverse"
        hs = 1.0 if contact else 0.0
        directions[mode] = {
            "motor_lag": vec(T_m_N_m=1.0),
            "motor": vec(omega_m_rad_s=1.0, T_hs_N_m=hs * c0["c"] / i),
            "wheel": vec(omega_w_rad_s=1.0, T_hs_N_m=-hs * c0["c"], T_load_N_m=c0["slip_damping"]),
            "shaft": vec(T_hs_N_m=1.0) if contact else None,
            "tyre": vec(T_load_N_m=1.0),
        }
    return ChannelForcing(dev, amplitudes, directions)


def channel_items(forcing: ChannelForcing, mode: str, A_scaled: np.ndarray, S_x: np.ndarray, sample_time_s: float,
                  pieces: int = PIECES) -> tuple[tuple[tuple[np.ndarray, ...], np.ndarray], ...]:
    """The band's injection of one mode (``ModeSystem.param_items``, one item): per channel its :data:`PIECES`
    sampled directions times the amplitude, and one box for every channel's variation inside the sub-intervals
    (scaled coordinates, ``A_scaled`` the mode's continuous model in them)."""
    from hybridcert.certificates.band import window_forcing  # the band imports this module

    n = len(S_x)
    columns: list[np.ndarray] = []
    weights: list[np.ndarray] = []
    box = np.zeros(n)
    for name in CHANNELS:
        direction = forcing.directions[mode][name]
        amplitude = forcing.amplitudes[name]
        if direction is None or amplitude == 0.0:
            continue
        dirs, bx = window_forcing(A_scaled, direction / S_x, sample_time_s, pieces, DERIVATIVE_GRID)
        columns.append(dirs)
        weights.append(np.full(dirs.shape[1], amplitude))
        box += bx * amplitude
    if not columns:
        return ()
    # one injection of every column: its bound |Pi X| w is the sum of the columns' |Pi x_j| w_j
    return (((np.hstack([*columns, np.eye(n)]),), np.concatenate([*weights, box])),)


def forcing_data(forcing: ChannelForcing) -> dict[str, Any]:
    """The stored form: the coefficients' deviations and the channels' amplitudes."""
    return {"deviations": dict(forcing.deviations), "amplitudes": dict(forcing.amplitudes)}
