# A partial design spec, the SUV's of docs/own-powertrain.md (docs/examples/suv_spec.yaml): every other value is the
# default spec's (synthesis/default_spec.yaml).
# The envelope declares the car: a 250 N m motor, shaft torque up to 0.96 x 9.7 x 250 / 2 = 1164 N m.
envelope: {T_m_N_m: 250, T_m_ref_N_m: 250, T_hs_N_m: 1300, omega_m_rad_s: 1150}
# A lower loaded process noise than the default 3e4 certifies the tyre-load schedule of the Kalman gain on this car.
kalman: {loaded: {T_load_process_noise: 1.0e4}}
