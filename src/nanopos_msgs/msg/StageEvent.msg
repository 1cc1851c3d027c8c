# Something that happened to the stage (published on <axis>/stage_events, and recorded).
std_msgs/Header header
uint64 sample               # sample index at which it took effect
string event                # payload_on | payload_off | fault | fault_cleared | safe_state | ...
float64 value
string detail
