# What a robot controller reports: its own estimate of where it is, and how its current waypoint goes.
std_msgs/Header header
string robot
float64 x
float64 y
float64 z
float64 yaw        # radians, counter-clockwise from east
uint32 epoch
int64 seq          # the waypoint being followed (-1: none yet)
bool reached
bool stalled
bool enabled
float64 odometry   # metres driven (wheel encoders) or flown
