# §3.6, fig. 3.21: PI² with and without the conditional-integrator anti-windup when the actuator
# saturates, on a 10 Hz, 1 µm triangle. The stage node's amplifier limit is symmetric, so the
# input is limited to ±25 V (the thesis' [−25, 100] V clips only the negative extreme; the kernel
# reproduction `nanopos reproduce fig3.21` has the exact asymmetric limits and the sensor case).
name: ch3_antiwindup
description: PI² anti-windup under input saturation (§3.6, fig. 3.21)
reproduces: "fig. 3.21 (input saturation)"
duration_s: 0.2
mode: composed
stage: {preset: table_3_1, seed: 0, amplifier_limit_v: 25.0, sensor_noise_density: 0.0}
trajectory: {trajectory: modified_triangle, frequency_hz: 10.0, amplitude_m: 1.0e-6, linear_fraction: 0.9}
runs:
  - name: with_anti_windup
    nodes: [pi2_controller]
    parameters: {pi2_controller: {feedback_limit_v: 1.0, threshold: 1.0}}
  - name: without_anti_windup
    nodes: [pi2_controller]
    parameters: {pi2_controller: {feedback_limit_v: 1000.0, threshold: 1000.0}}   # |u_c| < 110 V: sat() never active, plain PI²
analysis: {skip_s: 0.0}
quick: {duration_s: 0.1}
