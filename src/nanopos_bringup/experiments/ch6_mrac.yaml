# Chapter 6: MRAC (Table 6.2, §6.4.2) on the Table 6.1 stage at 40 kHz tracking a 50 Hz, 3 µm
# triangle, the payload added at 5 s; the adaptive law's estimates go to /x/estimates (fig. 6.8).
# `nanopos reproduce 6.3 6.4 6.8` has the kernel reproduction.
name: ch6_mrac
description: MRAC with a payload change (§6.5, Table 6.3, fig. 6.8)
reproduces: "Table 6.3 (case 1 → 2)"
duration_s: 10.0
mode: composed
stage: {preset: table_6_1_payload, seed: 1, payload_on: false}
trajectory: {trajectory: modified_triangle, frequency_hz: 50.0, amplitude_m: 1.5e-6, linear_fraction: 1.0}
runs:
  - name: mrac
    nodes: [mrac_controller]
    parameters: {mrac_controller: {plant_preset: table_6_1_no_payload}}
events:
  - {at_s: 5.0, event: payload_on}
analysis: {skip_s: 1.0}
quick: {duration_s: 1.0, events: [{at_s: 0.5, event: payload_on}], analysis: {skip_s: 0.2}}
