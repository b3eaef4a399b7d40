"""The per-mode affine models in observer coordinates, written out in closed form (numpy only).

``hybridcert check`` uses this to confirm that the matrices a gain file was certified for are those of the
parameters it names, without CasADi. Tests hold it equal to the CasADi-derived models to 1e-12. Observer
coordinates ``x = [T_m, omega_m, omega_w, T_hs, T_load]``, ``u = [T_m_ref, T_hb]``, ``d = [dT_load/dt]``,
``y = [T_m, omega_m, omega_w]``; per driven wheel, with the gearbox efficiency on the reflected shaft torque.
"""

from __future__ import annotations

import numpy as np

MODE_LABELS = ("negative_contact", "traverse", "positive_contact")


def observer_mode_matrices(parameters: dict) -> dict[str, dict[str, np.ndarray]]:
    """{mode label: {A, B, C, F}} from a parameter mapping with the YAML names."""
    m, d, w = parameters["motor"], parameters["driveline"], parameters["wheel"]
    tau, Jm, bm = m["time_constant_s"], m["inertia_kg_m2"], m["viscous_friction_N_m_s_per_rad"]
    i, eta, n = d["gear_ratio"], d["efficiency"], d["half_shaft_count"]
    k, c = d["half_shaft_stiffness_N_m_per_rad"], d["half_shaft_damping_N_m_s_per_rad"]
    Jw, bw = w["inertia_kg_m2"], w["viscous_friction_N_m_s_per_rad"]
    A_contact = np.array([
        [-1 / tau, 0, 0, 0, 0],
        [1 / Jm, -bm / Jm, 0, -n / (eta * i * Jm), 0],
        [0, 0, -bw / Jw, 1 / Jw, -1 / Jw],
        [c / (i * Jm), k / i - c * bm / (i * Jm), c * bw / Jw - k, -(n * c / (eta * i**2 * Jm) + c / Jw), c / Jw],
        [0, 0, 0, 0, 0],
    ])
    A_traverse = np.array([
        [-1 / tau, 0, 0, 0, 0],
        [1 / Jm, -bm / Jm, 0, 0, 0],
        [0, 0, -bw / Jw, 0, -1 / Jw],
        [0, 0, 0, 0, 0],
        [0, 0, 0, 0, 0],
    ])
    B_contact = np.array([[1 / tau, 0], [0, 0], [0, -1 / Jw], [0, c / Jw], [0, 0]])
    B_traverse = np.array([[1 / tau, 0], [0, 0], [0, -1 / Jw], [0, 0], [0, 0]])
    C = np.hstack([np.eye(3), np.zeros((3, 2))])
    F = np.array([[0.0], [0.0], [0.0], [0.0], [1.0]])
    contact = {"A": A_contact, "B": B_contact, "C": C, "F": F}
    traverse = {"A": A_traverse, "B": B_traverse, "C": C.copy(), "F": F.copy()}
    return {"negative_contact": contact, "traverse": traverse, "positive_contact": dict(contact)}
