# Chapter 5: open-loop identification of the Table 5.1 stage at 10 kHz from a 1 V PRBS excitation
# (u = r/K with K = 1e-6 m/V and a 1e-6 "m" PRBS: a 1 V signal), the payload removed half-way;
# the identifier node (HEKF, T_s/4 sub-steps) publishes /x/estimates, recorded and analysed.
# The thesis ran 200 s with the change at about 100 s; `nanopos reproduce 5.2` has Table 5.2.
name: ch5_identification
description: Online identification with a payload change (§5.4, Table 5.2)
reproduces: "Table 5.1 / 5.2 (PRBS)"
duration_s: 20.0
mode: composed
stage: {preset: table_5_1_payload, seed: 1, payload_on: true}
trajectory: {trajectory: band_limited_noise, rms_m: 0.5e-6, bandwidth_hz: 1000.0, seed: 3}
runs:
  - name: hekf
    nodes: [feedforward_controller, identifier]
    parameters:
      feedforward_controller: {plant_preset: table_5_1_payload, linear_gain: 1.0e-6}
      identifier: {method: hekf}
events:
  - {at_s: 10.0, event: payload_off}
analysis: {skip_s: 0.0}
quick: {duration_s: 2.0, events: [{at_s: 1.0, event: payload_off}]}
