# Decimated samples of one composed loop, for live display (the Foxglove bridge), SI units.
# Published on /<axis>/display by the composed loop only while it has a subscriber, about 20
# messages per second of wall time; the samples are those with k = 0 (mod round(fs /
# display_rate_hz)), at most display_rate_hz of them per second of wall time (whole frames are
# left out when the loop runs faster than real time). All arrays have the length of `sample`;
# an empty array: the loop has no such signal (control_voltage without a controller).
std_msgs/Header header        # stamp: time of the first displayed sample, sample[0] / fs (sim time)
float64 sample_rate_hz        # fs of the loop, Hz
uint64[] sample               # k, sample index of each displayed sample
float64[] position            # r, reference position, m
float64[] velocity            # dr/dt, reference velocity, m/s
float64[] displacement        # y_m, ADC reading of the anti-aliased sensor, m
float64[] true_displacement   # w, m: simulation truth (never used by a control law)
float64[] control_voltage     # u, total command at the u_a scale (feed-forward + feedback), V
float64[] feedforward_voltage # u_ff, the feed-forward part of u, V
float64[] applied_voltage     # u_a at the actuator after the amplifier, V
float64[] force_voltage       # v_f of the piezoelectric force transducer, V  (3.4)
float64[] charge              # q on the actuator electrodes, C  (3.3)
