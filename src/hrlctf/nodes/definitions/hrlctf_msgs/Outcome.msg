# How a match ended. winner: 0 blue, 1 red, 2 draw. reason: "capture", "elimination" or "time limit".
std_msgs/Header header
int8 winner
string reason
uint32 decisions
float64 sim_time     # simulated seconds
float64 wall_time    # seconds it took
int32[2] kills       # enemy units killed by blue and by red
int32[2] ground_left # alive ground units of blue and red at the end
uint32 faults
uint32 events
