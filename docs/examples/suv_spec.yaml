# Design spec for the SUV (docs/own-powertrain.md). Every other key is derived from the car.
# The envelope declares the car: a 250 N m motor, shaft torque up to 0.96 x 9.7 x 250 / 2 = 1164 N m (the default
# spec's motor is 144 N m). The tip-out and tip-in stay inside the default envelope anyway (T_hs 266.9 / 415.2 N m).
envelope: {T_m_N_m: 250, T_m_ref_N_m: 250, T_hs_N_m: 1300, omega_m_rad_s: 1150}
# Every key not set here is derived from the car (synthesize --params). With the default loaded gain (3e4) the
# tyre-load schedule does not certify and the derivation turns it off (one steady gain: rho = 0.10632 <=
# e^(-lambda_req D) = 0.110803 at the derived lambda_req = 110 1/s). 1e4 certifies the schedule (rho = 0.10515 <=
# 0.108609, lambda_req = 111 1/s). verify tip-out, seed 0: T_hs max error 4.686 N m = 1.76 % of peak (one gain:
# 4.922 = 1.84 %), noise-free 1.956 N m (2.483); tip-in 4.257 N m (4.525). The price is rms: 0.786 N m on the
# tip-out (0.676).
kalman: {loaded: {T_load_process_noise: 1.0e4}}
# load_rate_bound_N_m_per_s is derived: 2 x the largest unknown load rate of the car's noise-free runs with the
# pressure noise's term (2.26e4 N m/s); verify measures d at 5 746 (tip-out), 5 265 (tip-in) and 6 774 N m/s (sine),
# all with noise (the total dT_load/dt is 23 782 / 36 895 / 10 552 N m/s).
