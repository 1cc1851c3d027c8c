# The actuator's hysteresis as the input disturbance d_u of (2.34)-(2.36), per sample, and the
# Coleman-Hodgdon parameters in force (model truth in the stage, estimates in the compensator).
std_msgs/Header header      # stamp: time of the first sample, k0 / fs (sim time)
uint64 first_sample
float64 sample_rate_hz
float64[] disturbance       # d_u, V
float64 alpha               # Coleman-Hodgdon alpha (2.1), -
float64 beta                # beta, -
float64 gamma               # gamma, -
float64 linear_gain         # K of the linear feed-forward (2.9), m/V
