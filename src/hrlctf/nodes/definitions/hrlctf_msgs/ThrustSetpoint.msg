# A UAV's position loop asks its attitude loop (which runs with the physics) for a thrust vector and a heading.
std_msgs/Header header
string robot
float64[3] force   # desired thrust (N), world frame; all zero: motors off
float64 yaw        # desired heading (rad, counter-clockwise from east)
