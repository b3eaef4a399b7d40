"""The per-mode affine models in observer coordinates, written out in closed form (numpy only).

``hybridcert check`` uses this to confirm that the matrices a gain file was certified for are those of the
parameters it names, without CasADi. Tests hold it equal to the CasADi-derived models to 1e-12. Observer
coordinates ``x = [T_m, omega_m, omega_w, T_hs, T_load]``, ``u = [T_m_ref, T_hb]``, ``d = [dT_load/dt]``
(the residual load rate), ``y = [T_m, omega_m, omega_w]``; per driven wheel, with the gearbox efficiency on the
reflected shaft torque. With a tyre linearisation speed ``v0`` the load row is the tyre's (models.mode_models):
``dT_load/dt = d_t domega_w/dt - d_t n T_load / (m r^2) + d`` with ``d_t = r^2 F_z B C D / sqrt(v0^2 + v_floor^2)``
(the magic formula's slope at zero slip is ``F_z B C D``).
"""

from __future__ import annotations

import numpy as np

GRAVITY_M_PER_S2 = 9.81
"""As in models.parameters (this module must not import the CasADi side)."""


def tyre_slip_damping(parameters: dict, speed_m_s: float) -> float:
    """d_t = dT_load/domega_w at free rolling at ``speed_m_s`` [N m s/rad], per driven wheel."""
    v, w, t = parameters["vehicle"], parameters["wheel"], parameters["tyre"]
    n = parameters["driveline"]["half_shaft_count"]
    F_z = v["mass_kg"] * GRAVITY_M_PER_S2 * v["front_axle_load_fraction"] / n
    r = w["radius_m"]
    return r * r * F_z * t["B"] * t["C"] * t["D"] / np.sqrt(speed_m_s**2 + t["slip_speed_floor_m_s"] ** 2)


def tyre_load_rate_offset(parameters: dict, speed_m_s: float | None) -> float:
    """The tyre load row's constant term [N m/s]: ``(d_t / r) (drag + rolling resistance) / m`` at free rolling
    at ``speed_m_s`` (0 without a tyre model), as models.mode_models.load_rate_offset."""
    if speed_m_s is None:
        return 0.0
    v = parameters["vehicle"]
    r = parameters["wheel"]["radius_m"]
    drag = 0.5 * v["air_density_kg_per_m3"] * v["drag_coefficient"] * v["frontal_area_m2"] * speed_m_s**2
    rolling = v["mass_kg"] * GRAVITY_M_PER_S2 * v["rolling_resistance_coefficient"] * np.tanh(speed_m_s / 0.1)
    return float(tyre_slip_damping(parameters, speed_m_s) / r * (drag + rolling) / v["mass_kg"])


def observer_mode_matrices(parameters: dict, tyre_speed_m_s: float | None = None
                           ) -> dict[str, dict[str, np.ndarray]]:
    """{mode label: {A, B, C, F}} from a parameter mapping with the YAML names (``tyre_speed_m_s``: the tyre
    load model linearised at that speed; None: the constant-load model)."""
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
    if tyre_speed_m_s is not None:
        d_t = tyre_slip_damping(parameters, tyre_speed_m_s)
        relax = d_t * n / (parameters["vehicle"]["mass_kg"] * parameters["wheel"]["radius_m"] ** 2)
        for A, B in ((A_contact, B_contact), (A_traverse, B_traverse)):
            A[4, :] = d_t * A[2, :]
            A[4, 4] -= relax
            B[4, :] = d_t * B[2, :]
    C = np.hstack([np.eye(3), np.zeros((3, 2))])
    F = np.array([[0.0], [0.0], [0.0], [0.0], [1.0]])
    contact = {"A": A_contact, "B": B_contact, "C": C, "F": F}
    traverse = {"A": A_traverse, "B": B_traverse, "C": C.copy(), "F": F.copy()}
    return {"negative_contact": contact, "traverse": traverse, "positive_contact": dict(contact)}


def brake_gain(parameters: dict) -> float:
    """The brake torque per wheel-cylinder pressure ``T_hb / p_FW = 2 mu_pad pi r_piston^2 r_eff`` [N m/Pa]
    (two pads), as the runtime constant ``runtime.T_hb_N_m_per_Pa`` of a synthesized gain file."""
    b = parameters["brake"]
    return 2.0 * b["pad_friction_coefficient"] * np.pi * b["piston_radius_m"] ** 2 * b["effective_radius_m"]


def noise_radius(parameters: dict, noise_sigmas: float, output_scales: dict[str, float]) -> float:
    """n_bar: the Euclidean bound of the scaled measurement noise, ``noise_sigmas`` standard deviations plus half a
    quantum per measured channel, each over its output scale (as synthesis.design.noise_radius).

    Parameters
    ----------
    parameters : dict
        The parameter mapping (its ``sensors`` group).
    noise_sigmas : float
        Standard deviations per channel (the spec's ``noise_sigmas``).
    output_scales : dict
        ``{output name: scale}`` of the measured outputs, in the observer's output order.

    Returns
    -------
    float
    """
    per_channel = channel_noise_bounds(parameters, noise_sigmas)
    return float(np.linalg.norm([per_channel[name] / S for name, S in output_scales.items()]))


MEASURED_CHANNELS = {"T_m_N_m": "T_m", "omega_m_rad_s": "omega_m", "omega_w_rad_s": "omega_w"}
"""The measured outputs and the prefix of their sensor fields (``<prefix>_noise_std_<unit>``, ``_quantum_``)."""


def _sensor(parameters: dict, output: str, kind: str) -> float:
    s = parameters["sensors"]
    prefix, unit = MEASURED_CHANNELS[output], output[len(MEASURED_CHANNELS[output]) + 1:]
    return float(s[f"{prefix}_{kind}_{unit}"])


def channel_noise_bounds(parameters: dict, noise_sigmas: float) -> dict[str, float]:
    """Per measured channel [its unit]: ``noise_sigmas`` standard deviations plus half a quantum."""
    return {o: noise_sigmas * _sensor(parameters, o, "noise_std") + 0.5 * _sensor(parameters, o, "quantum")
            for o in MEASURED_CHANNELS}


def channel_noise_variances(parameters: dict) -> dict[str, float]:
    """Per measured channel [its unit squared]: the noise variance plus the quantisation's ``q^2 / 12``."""
    return {o: _sensor(parameters, o, "noise_std") ** 2 + _sensor(parameters, o, "quantum") ** 2 / 12.0
            for o in MEASURED_CHANNELS}
