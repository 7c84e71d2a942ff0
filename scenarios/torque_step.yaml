# Paper §5.2: a brake-efficiency fault. From 6 s the actuator applies 200 N·m
# less than the ECU commands; the controller is not told.
name: torque_step
description: Dry runway, applied torque 200 N·m below the command from 6 s (paper §5.2)
runway: dry
initial:
  speed_mps: 50.0
stop_speed_mps: 1.0
max_time_s: 60.0
controller:
  name: eso_ismc
  rate_hz: 1000
  gains: {omega0: 500.0, c: 0.1, k1: 1500.0, eta: 0.0001}
events:
  - at_s: 6.0
    torque_offset_nm: -200.0
checks:
  recovery_time_s: {max: 0.3}
