# The main job (`make demo`): DI control (§3.4.6, Table 3.6) of the Table 3.1 stage tracking the
# 80 Hz, 1 µm modified triangle of §3.5, on the full stage: Coleman–Hodgdon hysteresis, 7.9 pm/√Hz
# sensor noise, 16-bit DAC/ADC quantisation and both Butterworth filters. Composed mode.
name: demo
description: DI control of the Table 3.1 stage tracking an 80 Hz, 1 µm triangle (thesis §3.5)
duration_s: 0.25
mode: composed
axis: x
stage:
  preset: table_3_1
  seed: 1
  hysteresis_enabled: true
trajectory:
  trajectory: modified_triangle
  frequency_hz: 80.0
  amplitude_m: 1.0e-6
  linear_fraction: 0.9
  derivatives: 2
runs:
  - name: di
    nodes: [di_controller]
    parameters:
      di_controller: {integral_gain: 6.68e+10, filter_cutoff_hz: 2150.0}   # Table 3.6 in SI units
analysis:
  skip_s: 0.05      # the first four periods are the start-up transient
