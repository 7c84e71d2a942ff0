# Paper §5.4: parameter bias. The plant's mass and wheel inertia are 5 % below
# nominal (860 kg, 0.3 kg·m²); the controller keeps the nominal values.
# ESO-ISMC holds the slip; run with `--controller ismc` to see the eq. 14
# baseline keep a steady error (that run fails the check below, as it should).
name: param_bias
description: Dry runway, plant mass and wheel inertia -5 %, controller nominal (paper §5.4)
runway: dry
initial:
  speed_mps: 50.0
stop_speed_mps: 1.0
max_time_s: 60.0
aircraft:
  mass_kg: 817.0             # 860 kg - 5 %
  wheel_inertia_kgm2: 0.285  # 0.3 kg·m² - 5 %
controller:
  name: eso_ismc
  rate_hz: 1000
  gains: {omega0: 500.0, c: 0.1, k1: 1500.0, eta: 0.0001}
  nominal: {}                # the Table 2 values
checks:
  steady_slip_error: {from_s: 2.0, max: 0.001}
