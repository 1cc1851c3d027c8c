# Plug-in repetitive control (§4.3.1) around the Table 4.2 PI on the Table 4.1 stage, over the
# reference frequency (25-400 Hz, Table 4.5) and the W_T gain k_T (Table 4.5's 0.1-0.45 and
# beyond). Both analyses: (4.9) and the PI loop measures; the simulated run tracks the 13.5 µm
# linear-range modified triangle of figs. 4.16-4.18 with tau_delta minimising J (§4.4.2); the
# error is the measured e = W_a r - y_m of Table 4.5 over the last two periods.
name: rc_frequency_kt
description: RC + PI (Table 4.2) over reference frequency 25-400 Hz and k_T 0.1-0.6, Table 4.1 stage
analysis: both
stage:
  preset: table_4_1
  seed: 4
chain:
  sensor_gain: 1.3e+6          # §4.5.1: 6.5/5 V/µm scaling for the ranges below 20 µm
controller:
  scheme: rc
  params: {q_cutoff_hz: 2000.0, wt_cutoff_hz: 580.0, wt_gain: 0.45}   # Table 4.3
  inner: {scheme: pi}          # Table 4.2: k_p = 1 V/µm, k_i = 8.33e3 V/(µm s), f_c = 737 Hz
reference:
  trajectory: modified_triangle
  amplitude_m: 7.125e-6        # 13.5 µm linear range: alpha = 6.75 µm / h
  linear_fraction: 0.947368    # h = 13.5/14.25 (figs. 4.16-4.18)
  frequency_hz: 25.0
time: {periods: 30, window_periods: 2, error: measured}
grid:
  reference.frequency_hz: [25.0, 50.0, 100.0, 200.0, 400.0]
  controller.wt_gain: [0.1, 0.275, 0.45, 0.6]
plots:
  - {type: line, x: reference.frequency_hz, y: max_error_m, group: controller.wt_gain, logx: true, logy: true}
  - {type: line, x: reference.frequency_hz, y: rmse_m, group: controller.wt_gain, logx: true, logy: true}
  - {type: line, x: controller.wt_gain, y: rc_criterion_4_9, group: reference.frequency_hz}
  - {type: region, x: reference.frequency_hz, y: controller.wt_gain, metric: max_error_pct, logx: true}
