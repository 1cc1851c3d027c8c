# Model reference control with the Table 6.2 tuning, designed on the Table 6.1 model without
# payload (the nominal plant (6.1) is fixed), run with payloads from 0 to 40 g (the identified
# 15.7 g and beyond) and with the actuator gain drifting by ±90 %. Frequency domain: §3.3 measures.
name: mrc_payload_gain
description: MRC (Table 6.2, designed without payload) over payload 0-40 g and actuator gain x0.1-x1.9
analysis: frequency
stage:
  preset: table_6_1_no_payload
controller:
  scheme: mrc
  params: {filter_cutoff_hz: 1100.0, reference_model_cutoff_hz: 900.0, observer_cutoff_hz: 900.0}  # Table 6.2
grid:
  stage.payload_kg: {start: 0.0, stop: 0.04, num: 9}
  stage.gain_scale: {start: 0.1, stop: 1.9, num: 7}
plots:
  - {type: line, x: stage.payload_kg, y: bandwidth_hz, group: stage.gain_scale}
  - {type: line, x: stage.payload_kg, y: gain_margin_db, group: stage.gain_scale}
  - {type: line, x: stage.payload_kg, y: peak_t_db, group: stage.gain_scale}
  - {type: region, x: stage.payload_kg, y: stage.gain_scale, metric: stable}
