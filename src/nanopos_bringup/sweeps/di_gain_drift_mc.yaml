# Monte Carlo: the DI law of di_payload_gain on the Table 5.1 stage with a random actuator gain
# (uniform x0.1-x1.9) and natural frequency (normal, 3 % spread) at each of three payloads.
name: di_gain_drift_mc
description: DI (tuned without payload), seeded Monte Carlo over gain and frequency at three payloads
analysis: frequency
stage:
  preset: table_5_1_no_payload
controller:
  scheme: di
  params: {integral_gain: 5.33e+9, filter_cutoff_hz: 575.0}   # nanopos tune di --plant table_5_1_no_payload
grid:
  stage.payload_kg: [0.0, 0.02475, 0.05]
monte_carlo:
  samples: 40
  seed: 15
  parameters:
    stage.gain_scale: {distribution: uniform, low: 0.1, high: 1.9}
    stage.frequency_scale: {distribution: normal, mean: 1.0, std: 0.03}
plots:
  - {type: scatter, x: stage.gain_scale, y: bandwidth_hz, group: stage.payload_kg}
  - {type: scatter, x: stage.gain_scale, y: gain_margin_db, group: stage.payload_kg}
  - {type: region, x: stage.gain_scale, y: stage.frequency_scale, metric: stable}
