# Mapping for drive.csv, the CSV of another tool: ';' separated, ',' as the decimal mark, time in ms, a row every
# 2 ms, its own column names. 'channel' is the column, 'unit' the column's unit (a CSV stores none).
t_s: {channel: Zeit, unit: ms}
T_m_ref_N_m: {channel: MotMomSoll, unit: N m}
T_m_N_m: {channel: MotMom, unit: N m}
omega_m_rad_s: {channel: MotDrehzahl, scale: 0.10471975511965977, unit: rpm}
omega_w_rad_s: {channel: RadDrehzahl, unit: rad/s}
p_FW_Pa: {channel: Bremsdruck, scale: 1.0e+5, unit: bar}
csv: {separator: ";", decimal: ","}
