# Default EV powertrain: Lv et al., Table I, plus documented assumptions for what the paper does not publish.
# Every key carries its unit. A user's parameter file may be partial: it overrides these values key by key.
# "Table I" marks published values; every other value says where it comes from. Calibration notes: docs/calibration.md.
motor:
  time_constant_s: 0.05                     # paper, Eq. (1): tau_m = 0.05 s
  inertia_kg_m2: 0.05                       # assumption: rotor of a 45 kW PMSM (typ. 0.03-0.08 kg m^2)
  viscous_friction_N_m_s_per_rad: 0.005     # assumption: bearing + windage, ~1.5 N m at 300 rad/s
  max_torque_N_m: 144                       # Table I
  peak_power_W: 45000                       # Table I
driveline:
  gear_ratio: 7.881                         # Table I (total ratio i0 * ig)
  efficiency: 0.96                          # Table I; constant-efficiency gearbox (docs/calibration.md)
  backlash_half_gap_rad: 0.02               # assumption: total lash 2*alpha = 2.3 deg at the wheel side (typ. 1-4 deg)
  half_shaft_count: 2                       # paper, Eq. (2): two half-shafts
  half_shaft_stiffness_N_m_per_rad: 8000    # assumption: passenger-car half-shaft, 5-15 kN m/rad
  half_shaft_damping_N_m_s_per_rad: 30      # assumption: damping ratio ~0.2 of the 18 Hz first torsional mode
wheel:
  inertia_kg_m2: 1.0                        # assumption: 16" wheel + tyre + hub, per driven wheel
  viscous_friction_N_m_s_per_rad: 0.1       # assumption: bearing/drag torque, ~4 N m at 40 km/h
  radius_m: 0.295                           # Table I (nominal tyre radius)
vehicle:
  mass_kg: 1360                             # Table I
  wheelbase_m: 2.5                          # Table I
  drag_coefficient: 0.32                    # Table I (coefficient of air resistance)
  frontal_area_m2: 2.2                      # assumption: compact car
  rolling_resistance_coefficient: 0.012     # assumption: passenger tyre on dry asphalt
  air_density_kg_per_m3: 1.2                # ISA sea level, 20 C
  front_axle_load_fraction: 0.6             # assumption: front-motor compact car, static split
tyre:                                       # Pacejka magic formula, longitudinal; typical dry-asphalt values
  B: 10.0
  C: 1.9
  D: 1.0
  E: 0.97
  slip_speed_floor_m_s: 0.5                 # regularisation: slip = (r w - v) / sqrt(v^2 + floor^2)
brake:
  pad_friction_coefficient: 0.35            # Eq. (8) mu_b; typical organic pad
  piston_radius_m: 0.027                    # Eq. (8) r_FW; 54 mm caliper piston
  effective_radius_m: 0.11                  # Eq. (8) r_b; ~280 mm disc
  wheel_cylinder_stiffness_N_per_m: 3.0e6   # Eq. (9) k_FW; chosen so p_FW follows a 3 MPa step in ~60 ms
  valve_flow_coefficient: 0.62              # Eq. (9) C_d; sharp-edged orifice
  valve_area_m2: 2.0e-6                     # Eq. (9) A_v; 1.6 mm fully open inlet valve
  fluid_density_kg_per_m3: 850              # Eq. (9) rho_flu; DOT 4 brake fluid
  pressure_regularisation_Pa: 1.0e4         # sqrt(|dp|) is regularised below this pressure difference
sensors:
  sample_time_s: 0.001                      # ECU task rate, 1 kHz
  T_m_noise_std_N_m: 0.5                    # inverter torque estimate, ~0.3 % of full scale
  omega_m_noise_std_rad_s: 0.05             # resolver speed, filtered
  omega_w_noise_std_rad_s: 0.1              # ABS tooth-wheel speed
  p_FW_noise_std_Pa: 1.0e4                  # 0.1 bar on a 250 bar sensor
  T_m_quantum_N_m: 0.0625                   # CAN signal resolution 1/16 N m
  omega_m_quantum_rad_s: 0.01
  omega_w_quantum_rad_s: 0.01
  p_FW_quantum_Pa: 1.0e3
