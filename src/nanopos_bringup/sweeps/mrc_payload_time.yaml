# The experiment of §6.5 in simulation, without adaptation: the fixed MRC of Table 6.2 (designed
# without payload) tracking the 50 Hz, 3 µm triangle on the full simulated Table 6.1 stage
# (DAC/ADC, 10 kHz amplifier, sensor noise), payload 0-40 g, actuator gain x0.5-x1.5.
# Time domain: RMSE and maximum of r - w over the last two periods.
name: mrc_payload_time
description: fixed MRC (Table 6.2) tracking a 50 Hz 3 um triangle, payload 0-40 g, gain x0.5-x1.5
analysis: time
stage:
  preset: table_6_1_no_payload
  seed: 1
controller:
  scheme: mrc
  params: {filter_cutoff_hz: 1100.0, reference_model_cutoff_hz: 900.0, observer_cutoff_hz: 900.0}  # Table 6.2
reference: {trajectory: modified_triangle, frequency_hz: 50.0, amplitude_m: 3.0e-6, linear_fraction: 0.9}
time: {periods: 8, window_periods: 2, error: true}
grid:
  stage.payload_kg: {start: 0.0, stop: 0.04, num: 9}
  stage.gain_scale: [0.5, 1.0, 1.5]
plots:
  - {type: line, x: stage.payload_kg, y: max_error_m, group: stage.gain_scale}
  - {type: line, x: stage.payload_kg, y: rmse_m, group: stage.gain_scale}
