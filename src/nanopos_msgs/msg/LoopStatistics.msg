# Health of the loop executor, published once per frame.
std_msgs/Header header
string mode                 # composed | distributed | open_loop
uint64 samples              # samples stepped since start
uint64 frames               # frames published since start
uint64 overruns             # frames that took longer than their simulated duration allows (real-time pacing only)
uint64 dac_saturations      # samples the DAC clipped
uint64 amplifier_saturations  # samples the amplifier clipped at its +-110 V rails
uint64 adc_saturations      # samples the ADC clipped
uint64 rejected_samples     # non-finite measurements or references rejected
uint64 watchdog_trips       # times the watchdog put the actuator in its safe state
bool safe_state             # the actuator is held in its safe state now
float64 samples_per_second  # wall-clock stepping rate over the last frame
float64 frame_compute_time_mean_s
float64 frame_compute_time_max_s
