# Design spec for the SUV: its motor and shafts are bigger, so is the envelope; its tyre torque moves faster
envelope: {T_m_N_m: 250, T_m_ref_N_m: 250, T_hs_N_m: 1300, omega_m_rad_s: 1150}
load_rate_bound_N_m_per_s: 40000.0   # verify measured 23 782 N m/s on the tip-out, 36 895 N m/s on the tip-in
