# N consecutive samples of the reference trajectory (SI units), from the trajectory node.
std_msgs/Header header      # stamp: time of the first sample, k0 / fs (sim time)
uint64 first_sample         # k0, index of the first sample of this frame
float64 sample_rate_hz      # fs, Hz
float64[] position          # r, m
float64[] velocity          # dr/dt, m/s
float64[] acceleration      # d2r/dt2, m/s^2
