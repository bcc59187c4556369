# A controller's answer to a Waypoint: accepted, or rejected with the reason. (x, y, z) echo the target as the
# controller received it, so the planner can tell a corrupted message from a good one.
std_msgs/Header header
string robot
uint32 epoch
uint32 seq
bool accepted
string reason
float64 x
float64 y
float64 z
