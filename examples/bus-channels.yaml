# Mapping for bus.mf4 decoded with ev_powertrain.dbc: the names are the DBC's signals (also MCU_Status.MotorTorque,
# CAN1.MCU_Status.MotorTorque); the DBC's factors give the units below, the scale takes them to SI.
T_m_ref_N_m: MotorTorqueRequest                                   # VCU_TorqueRequest, every 10 ms, N m
T_m_N_m: MotorTorque                                              # MCU_Status, every 1 ms, N m
omega_m_rad_s: {channel: MotorSpeed, scale: 0.10471975511965977}  # MCU_Status, rpm -> rad/s (2 pi / 60)
omega_w_rad_s: {channel: WheelSpeedFL, scale: 0.9416195856873823}  # ESC_WheelSpeeds, every 2 ms, km/h -> rad/s
p_FW_Pa: {channel: BrakePressureFL, scale: 1.0e+5}                # ESC_BrakePressure, every 5 ms, bar -> Pa
