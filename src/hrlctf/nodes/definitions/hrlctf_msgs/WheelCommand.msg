# Wheel angular velocities (rad/s) for one ground robot, in the order of its joints.
std_msgs/Header header
string robot
float64[] velocity
