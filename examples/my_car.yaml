# My car: the small city car of examples/cars/city_car_large_lash.yaml (a large gear lash, a light rotor), copied
# here to be edited. Partial file: every other key is the bundled car's (hybridcert model --schema lists them).
motor:     {inertia_kg_m2: 0.025, max_torque_N_m: 110, peak_power_W: 35000}
driveline: {gear_ratio: 8.5, backlash_half_gap_rad: 0.05,
            half_shaft_stiffness_N_m_per_rad: 6000, half_shaft_damping_N_m_s_per_rad: 20}
wheel:     {inertia_kg_m2: 0.7, radius_m: 0.28}
vehicle:   {mass_kg: 950, frontal_area_m2: 2.0, drag_coefficient: 0.31, wheelbase_m: 2.3}
