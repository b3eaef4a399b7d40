# Design spec for the SUV: its motor and shafts are bigger, so is the envelope; Delta from `synthesize`'s advice
detection_delay_s: 0.015
min_dwell_s: 0.030
envelope: {T_m_N_m: 250, T_m_ref_N_m: 250, T_hs_N_m: 1300, omega_m_rad_s: 1150}
load_rate_bound_N_m_per_s: 30000.0   # measured 23 800 N m/s on the tip-out: the heavier car's tyre torque moves faster
