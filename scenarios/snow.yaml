# Paper §5.1: the ideal snow runway. Table 1 "Snow" coefficients, Table 2 aircraft.
name: snow
description: Ideal snow runway (paper §5.1)
runway: snow
initial:
  speed_mps: 50.0        # touchdown speed; the wheel rolls freely (slip 0)
stop_speed_mps: 1.0      # slip (eq. 4) is undefined at V = 0: the run ends here
max_time_s: 120.0
controller:
  name: eso_ismc
  rate_hz: 1000
  gains: {omega0: 500.0, c: 0.1, k1: 1500.0, eta: 0.0001}
checks:
  slip_rms_error: {max: 0.002}
  distance_efficiency: {min: 0.995}
