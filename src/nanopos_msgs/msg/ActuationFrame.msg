# N consecutive controller outputs (SI units, actuator-voltage scale u_a).
std_msgs/Header header      # stamp: time of the first sample, k0 / fs (sim time)
uint64 first_sample         # k0, index of the first sample of this frame
float64 sample_rate_hz      # fs, Hz
float64[] control_voltage   # u, total command at the u_a scale (feed-forward + feedback), V
float64[] feedforward_voltage  # u_ff, the feed-forward part, V
float64[] dac_voltage       # quantised DAC output (u / amplifier gain), V
