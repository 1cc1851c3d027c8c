# Damping integral control (§3.4.6) tuned for the Table 5.1 stage without payload, run with payloads
# from 0 to 50 g (the identified 24.75 g of Table 5.1 and beyond, on the lumped-mass fit of the two
# identified models) and with the actuator gain drifting by ±90 %. Frequency domain: §3.3 measures.
name: di_payload_gain
description: DI (tuned without payload) over payload 0-50 g and actuator gain x0.1-x1.9, Table 5.1 stage
analysis: frequency
stage:
  preset: table_5_1_no_payload
controller:
  scheme: di
  # `nanopos tune di --plant table_5_1_no_payload` (flatness cost (3.14) under (3.15)), SI units
  params: {integral_gain: 5.33e+9, filter_cutoff_hz: 575.0}
grid:
  stage.payload_kg: {start: 0.0, stop: 0.05, num: 11}
  stage.gain_scale: {start: 0.1, stop: 1.9, num: 7}
plots:
  - {type: line, x: stage.payload_kg, y: bandwidth_hz, group: stage.gain_scale}
  - {type: line, x: stage.payload_kg, y: gain_margin_db, group: stage.gain_scale}
  - {type: line, x: stage.payload_kg, y: phase_margin_deg, group: stage.gain_scale}
  - {type: region, x: stage.payload_kg, y: stage.gain_scale, metric: stable}
