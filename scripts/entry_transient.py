"""Analysis: how fast the contact estimator's T_hs^ can settle after an impact, in theory, with the default sensors.

The continuous-state observer is a Kalman filter of the observer model: after each identified switch it runs the
entry schedule (the Riccati recursion from ``P_0 = diag(kalman.entry_std^2)`` for ``entry_samples`` samples), then
the steady gain. This script propagates the error covariance of exactly that filter in the contact mode,

    E_(k+1) = (A - G_k C) E_k (A - G_k C)^T + G_k R G_k^T + Q,

from the entry covariance, and prints the standard deviation of the T_hs^ error against the samples since the
switch: for the spec's schedule (what the gain file runs), for the same prior with the Riccati recursion run on
(no switch to the steady gain), and for a structured prior, the traverse estimator's own steady covariance (what
the observer knows of the speeds just before an impact) with a T_hs uncertainty of ``--prior-T-hs`` N m. For each
schedule it also gives the dwell-time certificate's rho (``rho <= e^(-lambda_req D)`` is required), computed by
the synthesis code itself with that schedule in place of the spec's.

The T_hs^ error allowed on the noisy sine is 2 % of its 125 N m peak, 2.5 N m, from 15 ms after each transition.

Usage::

    python scripts/entry_transient.py [--spec FILE] [--prior-T-hs 5] [--inflate 1]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import scipy.linalg as sl
from rich.console import Console
from rich.table import Table

import hybridcert.synthesis.design as dz
from hybridcert.models.automaton import Mode
from hybridcert.models.parameters import load_params
from hybridcert.synthesis.spec import load_spec

AGES = (0, 5, 9, 12, 15, 17, 20, 25, 30)


def process_noise(spec, scaling, W: np.ndarray) -> np.ndarray:
    """``Q`` per sample on a mode's subspace (scaled), as :func:`synthesis.design.kalman_gains` builds it."""
    Sx = np.diag(scaling.S_x)
    q = np.array([getattr(spec.kalman.process_noise, n) for n in scaling.state_names]) / Sx**2
    return W.T @ np.diag(q) @ W * spec.sample_time_s


def riccati_schedule(A, C, Q, R, P0: np.ndarray, n: int) -> list[np.ndarray]:
    """The predictor gains ``A K_k`` of the Riccati recursion from ``P0`` for ``n`` samples."""
    gains, P = [], P0
    for _ in range(n):
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
        gains.append(A @ K)
        P = A @ (P - K @ C @ P) @ A.T + Q
        P = 0.5 * (P + P.T)
    return gains


def error_std(A, C, Q, R, E0: np.ndarray, schedule: list[np.ndarray], steady: np.ndarray, i: int, scale: float,
              n: int) -> np.ndarray:
    """Std of state ``i`` (physical units: ``scale``) of the filter running ``schedule`` then ``steady``."""
    E, out = E0, []
    for k in range(n):
        G = schedule[k] if k < len(schedule) else steady
        F = A - G @ C
        E = F @ E @ F.T + G @ R @ G.T + Q
        out.append(np.sqrt(E[i, i]) * scale)
    return np.array(out)


def schedule_spectral_radius(A: np.ndarray, C: np.ndarray, schedule: list[np.ndarray]) -> float:
    """Spectral radius of ``(A - G_(N-1) C) ... (A - G_0 C)``: a lower bound of the schedule's contraction in any
    P-norm, hence of the certificate's rho."""
    Phi = np.eye(A.shape[0])
    for G in schedule:
        Phi = (A - G @ C) @ Phi
    return float(np.max(np.abs(np.linalg.eigvals(Phi))))


def certified_rho(params, spec, contact_schedule: list[np.ndarray]) -> float:
    """The dwell-time rho of the Kalman design with ``contact_schedule`` as the entry schedule of both contact
    modes (they share A, C and the subspace, so one schedule serves both)."""
    original = dz.kalman_gains

    def patched(params_, spec_, mode, scaling_, time, T_load_process_noise=None):
        G, schedule = original(params_, spec_, mode, scaling_, time, T_load_process_noise)
        if time == "discrete" and T_load_process_noise is None and mode.mode != Mode.TRAVERSE:
            schedule = tuple(contact_schedule)
        return G, schedule

    dz.kalman_gains = patched
    try:
        modes, scaling, _ = dz.scaled_modes(params, spec)
        rhos = []
        for decouple in (True, False):
            try:
                family = dz.design_estimation_gains(params, spec, modes, scaling, "discrete", decouple, True,
                                                    kalman=True)
                rhos.append(dz.certify_dwell_time(params, spec, modes, scaling, family).rho)
            except dz.SynthesisError:
                pass
        return min(rhos) if rhos else float("inf")
    finally:
        dz.kalman_gains = original


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", type=Path, default=None, help="design spec (default: the bundled one)")
    parser.add_argument("--prior-T-hs", type=float, default=5.0, help="T_hs std of the structured prior [N m]")
    parser.add_argument("--inflate", type=float, default=1.0, help="factor on the traverse covariance in that prior")
    args = parser.parse_args(argv)
    params, spec = load_params(), load_spec(args.spec)
    modes, scaling, _ = dz.scaled_modes(params, spec)
    R = dz.measurement_noise_covariance(params, scaling)
    names = scaling.state_names
    Sx = np.diag(scaling.S_x)
    i_hs = names.index("T_hs_N_m")
    contact, traverse = modes[Mode.POSITIVE_CONTACT], modes[Mode.TRAVERSE]
    A, _, _, C = contact.restricted("discrete")
    W = contact.W
    Q = process_noise(spec, scaling, W)
    P_ss = sl.solve_discrete_are(A.T, C.T, Q, R)
    steady = A @ P_ss @ C.T @ np.linalg.inv(C @ P_ss @ C.T + R)
    p0 = (np.array([getattr(spec.kalman.entry_std, n) for n in names]) / Sx) ** 2
    P0_spec = W.T @ np.diag(p0) @ W
    At, _, _, Ct = traverse.restricted("discrete")
    Wt = traverse.W
    Pt = sl.solve_discrete_are(At.T, Ct.T, process_noise(spec, scaling, Wt), R)
    P_struct = Wt @ Pt @ Wt.T * args.inflate
    P_struct[i_hs, :] = P_struct[:, i_hs] = 0.0
    P_struct[i_hs, i_hs] = (args.prior_T_hs / Sx[i_hs]) ** 2
    P0_struct = W.T @ P_struct @ W
    n_entry = len(dz.kalman_gains(params, spec, contact, scaling, "discrete")[1])
    n = max(AGES) + 1
    i_o = int(np.argmax(W[i_hs]))  # T_hs in the subspace's coordinates
    cases = [
        (f"entry_std, {n_entry} samples (the gain file)", P0_spec, n_entry),
        ("entry_std, Riccati run on", P0_spec, n),
        (f"traverse P x{args.inflate:g} + T_hs {args.prior_T_hs:g} N m, {n_entry} samples", P0_struct, n_entry),
    ]
    table = Table(title="std of the T_hs^ error after a contact entry [N m] (default sensors)")
    table.add_column("entry prior / schedule")
    for age in AGES:
        table.add_column(f"{age} ms", justify="right")
    table.add_column("rho", justify="right")
    table.add_column("spectral radius", justify="right")
    for label, P0, length in cases:
        schedule = riccati_schedule(A, C, Q, R, P0, length)
        std = error_std(A, C, Q, R, P0, schedule, steady, i_o, Sx[i_hs], n)
        if length <= n_entry:
            rho = certified_rho(params, spec, schedule)
            rho_text = f"{rho:.3f}"
            radius_text = f"{schedule_spectral_radius(A, C, schedule):.3f}"
        else:
            rho_text = radius_text = "n/a (> D - Delta)"
        table.add_row(label, *(f"{std[a]:.2f}" for a in AGES), rho_text, radius_text)
    console = Console(highlight=False, width=160)
    console.print(table)
    required = float(np.exp(-spec.convergence_rate_per_s * spec.min_dwell_s))
    console.print(f"steady-state std {np.sqrt(P_ss[i_o, i_o]) * Sx[i_hs]:.2f} N m; the dwell-time certificate needs "
                  f"rho <= e^(-lambda_req D) = {required:.3f} (lambda_req {spec.convergence_rate_per_s:g} 1/s, "
                  f"D {1e3 * spec.min_dwell_s:g} ms); the noisy sine allows 2.5 N m", markup=False, soft_wrap=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
