# Current estimates of an adaptive law or identifier (SI units, see `units`).
uint8 STATUS_OK=0
uint8 STATUS_WARN=1
uint8 STATUS_ERROR=2
std_msgs/Header header      # stamp: time of the sample the estimates hold for
uint64 sample               # k, sample index of the estimates
string method               # rls | ial | ekf | hekf | mrac | hysteresis_rls ...
string[] names              # e.g. b0, a1, a0, f0_hz, zeta, dc_gain
string[] units              # unit of each value, e.g. m/(s^2 V), 1/s, 1/s^2, Hz, -, m/V
float64[] values
float64[] covariance_diagonal  # same length as values (NaN where not defined)
uint8 status
string status_message       # why WARN or ERROR (projection active, non-finite update, ...)
