# Default design spec (units in the names). What each value means: synthesis/spec.py; how the defaults were chosen: docs/calibration.md.
sample_time_s: 0.001
load_model: tyre                  # T_load follows the tyre's slip curve (linearised), or "constant" (the paper's)
tyre_linearisation_speed_m_s: 11.111  # 40 km/h, the speed of the calibration manoeuvres
detection_delay_s: 0.010          # Delta
min_dwell_s: 0.020                # D
convergence_rate_per_s: 50.0      # lambda_req
estimation_rate_per_s: 150.0      # least_gain only: the design rate (least gain at this rate)
estimation_method: kalman         # Kalman gains of the observer model, certified with a common P; or least_gain
kalman:
  process_noise:                  # white-noise intensity on each state [unit^2/s]
    T_m_N_m: 1.0
    omega_m_rad_s: 0.0
    omega_w_rad_s: 0.0
    T_hs_N_m: 0.0
    T_load_N_m: 3.0e3             # the residual load rate the tyre model leaves near free rolling
  loaded:                         # the steady gain under tyre load (the model's slip curve is linearised at 0)
    T_load_process_noise: 3.0e4   # [N^2 m^2/s]
    schedule_N_m: [150.0, 300.0]  # |T_load^|: the free-rolling gain below, the loaded one above, blended between
  entry_std:                      # the estimate's uncertainty when a mode is entered
    T_m_N_m: 0.5
    omega_m_rad_s: 0.2            # an impact identified a few samples late has moved the speeds by ~0.1-0.4
    omega_w_rad_s: 0.2
    T_hs_N_m: 10.0                # T_hs^ starts at the impact's shaft torque c omega_rel (runtime reset map)
    T_load_N_m: 10.0              # the traverse estimator follows T_load; the tyre model carries it through the impact
  entry_samples: 10               # gain schedule after each identified switch, <= (D - Delta) / T_s
noise_sigmas: 5.0                 # n_bar = 5 std + half a quantum per channel
threshold_factor: 2.0             # sigma = 2 x the certified residual noise floor
threshold: null                   # or a declared sigma (scaled residual units)
load_rate_bound_N_m_per_s: 20000.0  # |dT_load/dt|: tyre torque changes by 20 N m per ms at most
envelope:
  T_m_N_m: 144.0                  # the motor's torque limit (Table I)
  omega_m_rad_s: 1150.0           # 150 km/h on a 0.295 m tyre through 7.881
  twist_rate_rad_s: 5.0           # |omega_m / i - omega_w|: relative speed across the lash
  T_hs_N_m: 600.0                 # eta i T_max / n = 545 N m, plus 10 %
  T_load_N_m: 1200.0              # r F_z D: the tyre's adhesion limit per driven wheel
  T_m_ref_N_m: 144.0
  T_hb_N_m: 1800.0                # 10 MPa wheel pressure
  T_hs_jump_N_m: 150.0            # c x twist rate at an impact
  T_hs_loss_rate_N_m_per_s: 10000.0  # |dT_hs/dt| as contact is lost (the default scenarios: at most 2 400)
  loss_window_torque_N_m: 60.0    # until a loss of contact is identified: k x lash opened + c x its opening speed
  entry_window_torque_N_m: 150.0  # from an impact until it is identified: the plant's |T_hs|
  T_m_lag_N_m: 144.0              # |T_m_ref - T_m|: a step of the whole torque limit (the default scenarios: 50)
  motor_acceleration_rad_s2: 1500.0  # |domega_m/dt| (the default scenarios: at most 751, the tip-in)
  wheel_acceleration_rad_s2: 150.0   # |domega_w/dt| (the default scenarios: at most 66)
  T_m_ref_rate_N_m_per_s: 3000.0  # |dT_m_ref/dt| within a sample (the default scenarios: at most 1 500)
  p_FW_rate_Pa_per_s: 2.0e7       # |dp_FW/dt| within a sample (the default scenarios: at most 1.0e7)
error_scale:
  T_m_N_m: 0.5                    # the torque signal's noise level
  omega_m_rad_s: 0.05             # the resolver speed's noise level
  omega_w_rad_s: 0.1              # the wheel-speed noise level
  T_hs_N_m: 5.0                   # ~1 % of the nominal shaft torque
  T_load_N_m: 5.0
lmi:
  detection_cond_max: 300.0
  estimation_cond_max: 100.0
  detection_gain_norm_max: null
  estimation_gain_norm_max: null
motor_inertia_identification: true   # the runtime fits J_m over every traverse (no shaft torque there) and
                                    # runs the estimators on its model; needs motor.inertia_kg_m2 in uncertainty
uncertainty:                      # the parameter box the gain file covers: a fraction of the nominal value or [lower, upper]
  motor:                          # the twelve parameters the Monte Carlo perturbs, +-10 %
    time_constant_s: 0.10
    inertia_kg_m2: 0.10
    viscous_friction_N_m_s_per_rad: 0.10
  driveline:
    backlash_half_gap_rad: 0.10
    half_shaft_stiffness_N_m_per_rad: 0.10
    half_shaft_damping_N_m_s_per_rad: 0.10
  wheel:
    inertia_kg_m2: 0.10
    viscous_friction_N_m_s_per_rad: 0.10
  vehicle:
    mass_kg: 0.10
  tyre:
    B: 0.10
    D: 0.10
  brake:
    pad_friction_coefficient: 0.10
  # also supported, 0 (held at the nominal value) unless given: driveline.efficiency, vehicle.front_axle_load_fraction,
  # drag_coefficient, frontal_area_m2, rolling_resistance_coefficient, air_density_kg_per_m3, tyre.C,
  # slip_speed_floor_m_s, brake.piston_radius_m, effective_radius_m
