# The SUV of docs/own-powertrain.md (docs/examples/suv.yaml): a heavier car with a higher-ratio single-speed drive.
# Partial file: only what differs from the bundled car.
motor:     {inertia_kg_m2: 0.08, max_torque_N_m: 250, peak_power_W: 110000}
driveline: {gear_ratio: 9.7, backlash_half_gap_rad: 0.015, half_shaft_stiffness_N_m_per_rad: 12000,
            half_shaft_damping_N_m_s_per_rad: 40}
wheel:     {inertia_kg_m2: 1.6, radius_m: 0.36}
vehicle:   {mass_kg: 2100, frontal_area_m2: 2.8, drag_coefficient: 0.35}
