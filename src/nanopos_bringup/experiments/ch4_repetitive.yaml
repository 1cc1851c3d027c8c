# Chapter 4, Table 4.5: the Table 4.1 stage tracking a 25 Hz triangle over 13.5 µm with the
# optimal PI (Table 4.2) and with repetitive control plugged into it (k_T 0.45, f_Q 2 kHz).
# `nanopos reproduce 4.5` runs every row on the kernels.
name: ch4_repetitive
description: PI vs PI + repetitive control at 25 Hz, 13.5 µm (Table 4.5)
reproduces: "Table 4.5 (25 Hz, 13.5 µm rows)"
duration_s: 1.2
mode: composed
stage: {preset: table_4_1, seed: 1}
trajectory: {trajectory: modified_triangle, frequency_hz: 25.0, amplitude_m: 6.75e-6, linear_fraction: 0.9}
runs:
  - name: pi
    nodes: [pi_controller]
  - name: rc
    nodes: [rc_controller]
    parameters: {rc_controller: {reference_period_s: 0.04}}
analysis: {skip_s: 0.8}    # RC converges over the first periods (fig. 4.18a)
quick: {duration_s: 0.5, analysis: {skip_s: 0.3}}
