# §3.5: the six damping & tracking schemes of chapter 3 tracking an 80 Hz, 1 µm triangle on the
# Table 3.1 stage with hysteresis, sensor noise, quantisation and filters — each scheme with its
# thesis tuning (Tables 3.2–3.7). The summary shows RMSE and ME beside Table 3.8's last columns.
name: ch3_schemes
description: Chapter 3 schemes on the 80 Hz, 1 µm triangle (§3.5, Table 3.8 RMSE/ME)
reproduces: "Table 3.8 (RMSE, ME)"
duration_s: 0.1          # 8 periods
mode: composed
stage: {preset: table_3_1, seed: 1, hysteresis_enabled: true}
trajectory: {trajectory: modified_triangle, frequency_hz: 80.0, amplitude_m: 1.0e-6, linear_fraction: 0.9}
runs:
  - {name: ppf, nodes: [ppf_controller], expect: {rmse_m: 0.194e-6, max_error_m: 0.231e-6}}
  - {name: irc, nodes: [irc_controller], expect: {rmse_m: 0.173e-6, max_error_m: 0.213e-6}}
  - {name: iff, nodes: [iff_controller], expect: {rmse_m: 0.123e-6, max_error_m: 0.146e-6}}
  - {name: psd, nodes: [psd_controller], expect: {rmse_m: 0.178e-6, max_error_m: 0.218e-6}}
  - {name: di, nodes: [di_controller], expect: {rmse_m: 0.197e-6, max_error_m: 0.235e-6}}
  - {name: mrc, nodes: [mrc_controller], expect: {rmse_m: 0.108e-6, max_error_m: 0.159e-6}}
analysis: {skip_s: 0.05}  # the first four periods are the start-up transient
quick: {duration_s: 0.0625, analysis: {skip_s: 0.0375}}
