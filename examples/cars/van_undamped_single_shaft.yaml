# A loaded delivery van with one driven half-shaft and no shaft damping (the classic dead zone, c = 0): the only
# damping of the torsional mode is the tyre slip. Partial file: every other key is the bundled car's.
motor:     {inertia_kg_m2: 0.06, max_torque_N_m: 220, peak_power_W: 90000}
driveline: {gear_ratio: 9.0, backlash_half_gap_rad: 0.02, half_shaft_count: 1,
            half_shaft_stiffness_N_m_per_rad: 20000, half_shaft_damping_N_m_s_per_rad: 0}
wheel:     {inertia_kg_m2: 1.2, radius_m: 0.33}
vehicle:   {mass_kg: 2400, frontal_area_m2: 3.4, drag_coefficient: 0.36, front_axle_load_fraction: 0.55}
