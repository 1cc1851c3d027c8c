# Stability region of damping integral control (§3.4.6) over its two gains, the integral gain k_i
# (3.44) and the cut-off f_c of W_r = W_a (3.45), on the Table 5.1 stage with the 24.75 g payload
# attached. The point marked by `nanopos tune di --plant table_5_1_no_payload` (k_i = 5.33e9,
# f_c = 575 Hz) lies inside; the plot shows how far the payload moves the border.
name: di_gain_region
description: DI stability region and bandwidth over k_i x f_c, Table 5.1 stage with payload
analysis: frequency
stage:
  preset: table_5_1_payload
controller:
  scheme: di
  params: {integral_gain: 5.33e+9, filter_cutoff_hz: 575.0}
grid:
  controller.integral_gain: {start: 1.0e+9, stop: 4.0e+10, num: 8, log: true}
  controller.filter_cutoff_hz: {start: 200.0, stop: 2000.0, num: 8, log: true}
plots:
  - {type: region, x: controller.integral_gain, y: controller.filter_cutoff_hz, metric: stable, logx: true, logy: true}
  - {type: region, x: controller.integral_gain, y: controller.filter_cutoff_hz, metric: bandwidth_hz,
     logx: true, logy: true, file: region_bandwidth}
  - {type: line, x: controller.integral_gain, y: gain_margin_db, group: controller.filter_cutoff_hz, logx: true}
