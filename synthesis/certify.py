"""Certificate records from the designs: each with its statement, lhs/rhs and the data to recheck it.

The numbers are evaluated with the same formulas (:mod:`certificates.bounds`) that ``hybridcert check`` uses on
the stored data, so a record's ``holds`` is what the checker will find.
"""

from __future__ import annotations

import math

import numpy as np

from hybridcert.certificates import bounds
from hybridcert.certificates.records import (
    THRESHOLD_RHS_SLACK,
    ULTIMATE_BOUND_SLACK,
    Record,
    decay_assumptions,
    detection_delay_assumptions,
    detection_subjects,
    dwell_assumptions,
    dwell_subjects,
    estimation_subjects,
    threshold_assumptions,
)
from hybridcert.models.automaton import MODES
from hybridcert.synthesis.design import DetectionDesign, EstimationDesign

CHECK_TOLERANCE = 1e-9


def _rate_fields(time: str, rate: float) -> dict:
    return {"rate_per_s": rate} if time == "continuous" else {"contraction": rate}


def in_stay_decay(time: str, P, blocks) -> float:
    """The slowest decay of the steady gains inside a stay, in the common P compressed to each mode's subspace.

    Discrete: the largest per-sample contraction ``||P_o^1/2 (A_o - G_o C_o) P_o^-1/2||`` over every block's steady
    gain and loaded gain (every blend of the two contracts by no more: the P-norm is convex in the gain);
    continuous: the smallest rate beta [1/s] P certifies. ``P_o = W^T P W``. ``blocks`` are a dwell-time record's
    (``A, C, gain, W``, optionally ``loaded_gain``), as arrays or nested lists.
    """
    P = np.asarray(P, dtype=float)
    values = []
    for b in blocks:
        W = np.asarray(b["W"], dtype=float)
        A, C = np.asarray(b["A"], dtype=float), np.asarray(b["C"], dtype=float)
        Po = W.T @ P @ W
        for key in ("gain", "loaded_gain"):
            if b.get(key) is None:
                continue
            G = np.asarray(b[key], dtype=float)
            values.append(bounds.certified_contraction_discrete(A, C, G, Po) if time == "discrete"
                          else bounds.certified_rate_continuous(A, C, G, Po))
    return float(max(values) if time == "discrete" else min(values))


def in_stay_rate_per_s(time: str, value: float, sample_time_s: float) -> float:
    """The in-stay decay as a rate [1/s]: ``-ln(r) / T_s`` (discrete), beta itself (continuous)."""
    if time != "discrete":
        return float(value)
    return -math.log(value) / sample_time_s if value > 0 else math.inf


def cycle_claim(rho: float, rho_required: float, formula: str = "") -> str:
    """What the dwell-time record shows over one cycle, with its numbers (``formula``: how rho is formed)."""
    rel = "<=" if rho <= rho_required else ">"
    return (f"per-cycle contraction rho = {formula}{rho:.6g} {rel} e^(-lambda_req D) = {rho_required:.6g} over "
            "each stay of at least D")


def in_stay_claim(time: str, value: float, sample_time_s: float) -> str:
    """What is shown inside a stay, with its numbers: the steady gains' contraction r (and its rate) in P."""
    rate = in_stay_rate_per_s(time, value, sample_time_s)
    if time != "discrete":
        return f"inside a stay the error decays at beta = {rate:.7g} 1/s in P"
    verb = "contracts by" if value < 1 else "grows by at most"
    return f"inside a stay the error {verb} r = {value:.6g} per sample ({rate:.7g} 1/s) in P"


def _mismatch_data(items) -> list[dict]:
    return [{"plant_mode": m["plant_mode"], "M": m["M"], "x_box": m["x_box"], "N": m["N"], "u_box": m["u_box"]}
            for m in items]


def detection_records(designs: dict, spec, n_bar: float) -> list[Record]:
    out: list[Record] = []
    for mode in MODES:
        d: DetectionDesign = designs[mode]
        t = d.time
        base = {"A": d.A, "C": d.C, "gain": d.L, "P": d.P, "W": d.W, **_rate_fields(t, d.rate)}
        rate_txt = "(A - L C)^T P + P (A - L C) <= -2 beta P" if t == "continuous" else \
            "(A - L C)^T P (A - L C) <= r^2 P"
        if t == "continuous":
            lhs, rhs = d.rate, bounds.certified_rate_continuous(d.A, d.C, d.L, d.P)
        else:
            lhs, rhs = bounds.certified_contraction_discrete(d.A, d.C, d.L, d.P), d.rate
        out.append(Record(
            id=f"decay/detection/{t}/{mode.label}", kind="decay", time=t, mode=mode.label,
            statement=f"deviation generator of {mode.label}: {rate_txt}, on the mode's observable subspace",
            lhs=lhs, rhs=rhs, tolerance=CHECK_TOLERANCE * max(1.0, abs(rhs)),
            runtime_arrays=tuple(detection_subjects("decay", t, mode.label).values()),
            assumptions=decay_assumptions(),
            data={**base, "cond_P": bounds.condition_number(d.P), "overshoot_M": bounds.overshoot_constant(d.C, d.P),
                  "lmi_solves": d.lmi.solves, "non_optimal_statuses": list(d.lmi.non_optimal_statuses),
                  "gain_family": "detection"},
        ))
        noise = {"F": d.F, "noise_radius": n_bar, "load_rate_bound": spec.load_rate_bound_N_m_per_s}
        if spec.threshold is None:
            out.append(Record(
                id=f"threshold/{t}/{mode.label}", kind="threshold", time=t, mode=mode.label,
                statement=(f"sigma of {mode.label} is {spec.threshold_factor:g} x the certified residual noise "
                           "floor n_bar (1 + peak(L)) + d_bar peak(F) (discrete: l1 norm of the impulse response; "
                           "continuous: Lyapunov form)"),
                lhs=spec.threshold_factor * d.noise_floor, rhs=d.sigma * (1 + THRESHOLD_RHS_SLACK),
                tolerance=0.0,
                runtime_arrays=tuple(detection_subjects("threshold", t, mode.label).values()),
                assumptions=threshold_assumptions(n_bar, spec.noise_sigmas, spec.load_rate_bound_N_m_per_s),
                data={**base, **noise, "threshold_factor": spec.threshold_factor,
                      "sigma": d.sigma * (1 + THRESHOLD_RHS_SLACK)},
            ))
        delay_txt = "e^(-beta Delta)" if t == "continuous" else "r^ceil(Delta / T_s)"
        out.append(Record(
            id=f"detection_delay/{t}/{mode.label}", kind="detection_delay", time=t, mode=mode.label,
            statement=(f"Prop. 1: after the plant enters {mode.label}, ||delta|| <= ||C P^-1/2|| "
                       f"{delay_txt} Z0_P + noise floor <= sigma for t >= Delta (Z0_P from the envelope)"),
            lhs=d.lhs, rhs=d.sigma, tolerance=CHECK_TOLERANCE * d.sigma,
            runtime_arrays=tuple(detection_subjects("detection_delay", t, mode.label).values()),
            assumptions=detection_delay_assumptions(spec.detection_delay_s, d.sigma, spec.envelope.model_dump(),
                                                    n_bar, spec.load_rate_bound_N_m_per_s),
            data={**base, **noise, "mismatches": _mismatch_data(d.mismatches), "delay_s": spec.detection_delay_s,
                  "sample_time_s": spec.sample_time_s, "sigma": d.sigma, "Z0_P": d.Z0_P,
                  "jump_direction": d.jump_direction, "jump_magnitude": d.jump_magnitude, "J_P": d.J_P,
                  "shortest_certified_delay_s": d.shortest_delay_s,
                  "paper_form_shortest_delay_s": d.paper_shortest_delay_s,
                  "overshoot_M": bounds.overshoot_constant(d.C, d.P)},
        ))
    return out


def _estimation_decay_statement(est: EstimationDesign, mode: str, what: str, lhs: float, rhs: float,
                                sample_time_s: float) -> str:
    """A decay/estimation record's statement: its gain's in-stay decay in the common P, and the per-cycle claim."""
    t = est.time
    if t == "discrete":
        own = in_stay_claim(t, lhs, sample_time_s) + f" (<= the common r = {rhs:.6g})"
    else:
        own = in_stay_claim(t, rhs, sample_time_s) + f" (>= the design rate {lhs:.6g} 1/s)"
    own += ", once the entry schedule has run" if est.entry is not None else ""
    return (f"continuous-state observer in {mode}{what}, in the common P compressed to the mode's subspace: {own}; "
            f"across switches, {cycle_claim(est.rho, est.rho_required)} (dwell_time/{t})")


def _window_data(est: EstimationDesign) -> dict:
    """The discrete dwell record's windows of any length: out of contact the contact law's torque bound, into it
    the plant's T_hs bound (scaled), each with its forcing per contact mode (directions and box per unit torque);
    empty for the continuous family."""
    if est.windows is None:
        return {}
    (loss_t, entry_t), (loss_f, entry_f) = est.window_torques, est.window_forcings

    def listed(forcing: dict) -> list[dict]:
        return [{"mode": m.label, "directions": d, "box": b} for m, (d, b) in forcing.items()]

    return {"loss_torque": loss_t, "loss_forcing": listed(loss_f), "entry_torque": entry_t,
            "entry_forcing": listed(entry_f), "V_S": est.windows[0], "V_W": est.windows[1], "J_W": est.windows[2],
            "one_step_growth": est.windows[3]}


def _impact_data(est: EstimationDesign, modes) -> dict:
    """The dwell record's impact cycle (discrete family): the runtime settings it covers, the reset into each
    contact mode and its terms (:func:`hybridcert.synthesis.design.impact_cycle`)."""
    if est.impact is None:
        return {}
    i = est.impact
    return {"impact_shaft_torque": est.impact_shaft_torque, "impact_backdate_samples": est.impact_backdate_samples,
            "impact_resets": [{"to": a, "from": MODES.index(next(m for m in MODES if m.label == "traverse")),
                               "R": est.impact_reset} for a, m in enumerate(MODES) if m.label != "traverse"],
            "impact_forcing_magnitude": i.forcing_magnitude, "impact_mu": i.mu, "impact_contract": i.contract,
            "impact_forcing_gain": i.forcing_gain, "impact_noise_sum": i.noise_sum}


def estimation_records(est: EstimationDesign, modes, scaling, spec, n_bar: float) -> list[Record]:
    t = est.time
    out: list[Record] = []
    blocks = []
    for mode in MODES:
        sm = modes[mode]
        A, _, _, C = sm.restricted(t)
        G = sm.W.T @ est.gains[mode]
        Po = sm.W.T @ est.P @ sm.W
        kinds = [("estimation", G, "")]
        if est.loaded_gains is not None:
            kinds.append(("estimation_loaded", sm.W.T @ est.loaded_gains[mode],
                          " (the steady gain under tyre load; every blend with the free-rolling gain shares P)"))
        for family, gain, what in kinds:
            if t == "continuous":
                lhs, rhs = est.rate, bounds.certified_rate_continuous(A, C, gain, Po)
            else:
                lhs, rhs = bounds.certified_contraction_discrete(A, C, gain, Po), est.rate
            out.append(Record(
                id=f"decay/{family}/{t}/{mode.label}", kind="decay", time=t, mode=mode.label,
                statement=_estimation_decay_statement(est, mode.label, what, lhs, rhs, spec.sample_time_s),
                lhs=lhs, rhs=rhs, tolerance=CHECK_TOLERANCE * max(1.0, abs(rhs)),
                runtime_arrays=tuple(estimation_subjects(family, t, mode.label).values()),
                assumptions=decay_assumptions(),
                data={"A": A, "C": C, "gain": gain, "P": Po, "W": sm.W, **_rate_fields(t, est.rate),
                      "cond_P": bounds.condition_number(Po), "gain_family": family},
            ))
        block = {"mode": mode.label, "A": A, "C": C, "gain": G, "W": sm.W}
        if est.loaded_gains is not None:
            block["loaded_gain"] = sm.W.T @ est.loaded_gains[mode]
        if est.entry_gains is not None:
            block["entry_gains"] = [sm.W.T @ Ge for Ge in est.entry_gains[mode]]
        blocks.append(block)
    i_hs = scaling.state_names.index("T_hs_N_m")
    jump_dir = np.eye(est.P.shape[0])[:, [i_hs]]
    F = modes[MODES[0]].full(t)[2]
    out.append(Record(
        id=f"dwell_time/{t}", kind="dwell_time", time=t, mode=None,
        statement=("transitions at least D apart, each identified within Delta: "
                   + cycle_claim(est.rho, est.rho_required, "sqrt(mu) decay(D - Delta) growth(Delta) = ")
                   + " (the stay's entry, the wrong-mode window of at most Delta, the impact jump and the reset "
                   "counted), for stays of any length; "
                   + in_stay_claim(t, in_stay_decay(t, est.P, blocks), spec.sample_time_s)
                   + (" once the entry schedule has run" if est.entry is not None else "")
                   + (f" (the slowest steady gain, <= the common r = {est.rate:.6g} the bound uses; plus the noise "
                      "forcing)" if t == "discrete" else " (the slowest steady gain; plus the noise forcing)")
                   + "; lambda_req sets the per-cycle "
                   "requirement only; an entry confirmed by the impact (T_hs^ reset to c (omega_m^ / i - omega_w^), "
                   "the back-dated re-run) is a cycle of its own, and rho is the worse of the two; at the switch "
                   "instants ||zeta|| tends to within "
                   "Z = ||P^-1/2|| (sqrt(mu*) max_c [g (J_P + sigma_c + K_c) + (V_P + W_P) f] / (1 - rho) + K_0), "
                   "mu* = max(mu, the impact reset's mu)"
                   + ("; after each identified switch the entry gain schedule runs, so decay(D - Delta) is the "
                      "P-norm of the exact propagator of the schedule and W_P u its noise sum"
                      if est.entry is not None else "")
                   + ("; the steady gain is scheduled on |T_load^| between the free-rolling and the loaded gain, "
                      "so every product of steady closed loops is bounded by the common contraction"
                      if est.loaded_gains is not None else "")),
        lhs=est.rho, rhs=est.rho_required, tolerance=CHECK_TOLERANCE,
        runtime_arrays=dwell_subjects(t, tuple(m.label for m in MODES), est.loaded_gains is not None,
                                      est.entry_gains is not None),
        assumptions=dwell_assumptions(spec.min_dwell_s, spec.detection_delay_s, spec.convergence_rate_per_s,
                                      spec.envelope.model_dump(), n_bar, spec.load_rate_bound_N_m_per_s),
        data={"P": est.P, **_rate_fields(t, est.rate), "blocks": blocks,
              "closed_loops": [{"mode": m.label, "A_cl": est.closed_loops[m], "gain": est.gains[m]} for m in MODES],
              "resets": [{"to": i, "from": j, "R": R} for i, j, R in est.resets],
              "mismatches": [_mismatch_data(est.mismatches[m]) for m in MODES],
              "noise_radius": n_bar, "F": F, "load_rate_bound": spec.load_rate_bound_N_m_per_s,
              "jump_direction": jump_dir, "jump_magnitude": spec.envelope.T_hs_jump_N_m / scaling.S_x[i_hs, i_hs],
              "dwell_s": spec.min_dwell_s, "delay_s": spec.detection_delay_s, "sample_time_s": spec.sample_time_s,
              "rho_required": est.rho_required, "mu": est.mu, "window_growth": est.window_growth,
              "ultimate_bound": est.Z * (1 + ULTIMATE_BOUND_SLACK) if math.isfinite(est.Z) else math.inf,
              "V_P": est.V_P, "W_P": est.W_P, "J_P": est.J_P, "method": est.method,
              **({"entry_contract": est.entry[0], "entry_noise_sum": est.entry[1]} if est.entry else {}),
              **_impact_data(est, modes), **_window_data(est)},
    ))
    return out
