# Design spec for the SUV (docs/own-powertrain.md). Everything else is the default spec.
# The envelope declares the car: a 250 N m motor, shaft torque up to 0.96 x 9.7 x 250 / 2 = 1164 N m (the default
# spec's motor is 144 N m). The tip-out and tip-in stay inside the default envelope anyway (T_hs 266.9 / 415.2 N m).
envelope: {T_m_N_m: 250, T_m_ref_N_m: 250, T_hs_N_m: 1300, omega_m_rad_s: 1150}
# The default loaded gain (3e4) gives a tyre-load schedule with rho = 0.5288 > e^(-lambda_req D) = 0.3679, which
# synthesize drops with a warning (one steady gain, rho = 0.1063). 1e4 certifies the schedule (rho = 0.1051; 2e4
# does not: 0.5371). verify tip-out, seed 0: T_hs max error 4.876 N m = 1.83 % of peak (one gain: 5.081 = 1.90 %),
# noise-free 1.96 N m (2.488); tip-in 4.29 N m (4.527). The price is rms: 0.782 N m on the tip-out (0.670).
kalman: {loaded: {T_load_process_noise: 1.0e4}}
# load_rate_bound_N_m_per_s stays at the default 20 000: verify measures the unknown load rate d at 5 746 (tip-out),
# 5 265 (tip-in) and 6 774 N m/s (sine), all with noise (the total dT_load/dt is 23 782 / 36 895 / 10 552 N m/s).
