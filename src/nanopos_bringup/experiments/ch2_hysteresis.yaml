# Chapter 2, Table 2.2: open-loop tracking of a 5 µm, 5 Hz triangle on the ch. 2 stage (50 kHz)
# with Coleman–Hodgdon hysteresis — linear feed-forward u = r/K (2.9) against the adaptive
# hysteresis compensation (2.11)–(2.17). `nanopos reproduce 2.2 2.3` has every row of the tables.
name: ch2_hysteresis
description: Linear feed-forward vs adaptive hysteresis compensation (Table 2.2, 5 µm at 5 Hz)
reproduces: "Table 2.2 (5 µm, 5 Hz row)"
duration_s: 2.0
mode: composed
stage: {preset: table_2_1, seed: 1, hysteresis_enabled: true, hysteresis_set: 5um_5hz}
trajectory: {trajectory: modified_triangle, frequency_hz: 5.0, amplitude_m: 5.0e-6, linear_fraction: 0.9}
runs:
  - name: linear_feedforward
    nodes: [feedforward_controller]
    parameters: {feedforward_controller: {plant_preset: table_2_1}}
    expect: {max_error_m: 0.54e-6}
  - name: compensation
    nodes: [hysteresis_compensator]
    expect: {max_error_m: 0.055e-6}
analysis: {skip_s: 1.0}
quick: {duration_s: 0.8, analysis: {skip_s: 0.4}}
