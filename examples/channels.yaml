# Mapping for drive.mf4 (an MDF4 log with decoded channels at their own rates and units):
# observer signal: channel in the file, scale (channel unit -> SI), offset (SI). docs/replay-mdf.md explains the keys.
T_m_ref_N_m: MotTrqCmd                                            # 100 Hz, N m already
T_m_N_m: MotTrq                                                   # 100 Hz, N m
omega_m_rad_s: {channel: MotSpd, scale: 0.10471975511965977}      # 1 kHz, rpm -> rad/s (2 pi / 60)
omega_w_rad_s: {channel: WheelSpeedFL, scale: 0.9416195856873823}  # 500 Hz, km/h -> rad/s (1 / (3.6 x 0.295 m))
p_FW_Pa: {channel: BrkPrsFL, scale: 1.0e+5}                       # 200 Hz, bar -> Pa
