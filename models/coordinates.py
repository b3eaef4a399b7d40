"""The names of the two coordinate sets and of the signals (light: no CasADi, so name look-ups stay cheap).

The paper's coordinates are x = [T_m, omega_m, omega_w, theta_d, theta_b, T_hs] with the tyre torque as the
disturbance; the observer's are x = [T_m, omega_m, omega_w, T_hs, T_load] with the load rate as the disturbance
(docs/design.md §3). :mod:`.mode_models` derives the matrices in both.
"""

from __future__ import annotations

COORDINATES: tuple[str, ...] = ("paper", "observer")
"""The coordinate sets, by name."""

SIGNAL_NAMES: dict[str, dict[str, tuple[str, ...]]] = {
    "paper": {
        "states": ("T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "theta_d_rad", "theta_b_rad", "T_hs_N_m"),
        "disturbances": ("T_load_N_m",),
    },
    "observer": {
        "states": ("T_m_N_m", "omega_m_rad_s", "omega_w_rad_s", "T_hs_N_m", "T_load_N_m"),
        "disturbances": ("T_load_rate_N_m_per_s",),
    },
}
INPUT_NAMES = ("T_m_ref_N_m", "T_hb_N_m")
OUTPUT_NAMES = ("T_m_N_m", "omega_m_rad_s", "omega_w_rad_s")
