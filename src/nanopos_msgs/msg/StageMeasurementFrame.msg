# N consecutive samples of what the stage's instrumentation reports (SI units).
std_msgs/Header header      # stamp: time of the first sample, k0 / fs (sim time)
uint64 first_sample         # k0, index of the first sample of this frame
float64 sample_rate_hz      # fs, Hz
float64[] applied_voltage   # u_a at the actuator after the amplifier, V
float64[] displacement      # y_m, ADC reading of the anti-aliased sensor, m
float64[] force_voltage     # v_f of the piezoelectric force transducer, V  (3.4)
float64[] charge            # q on the actuator electrodes, C  (3.3)
float64[] shunt_voltage     # voltage across the series shunt Z(s) = sL + R, V (fig. 3.10)
float64[] true_displacement # w, m: simulation truth (never used by a control law)
