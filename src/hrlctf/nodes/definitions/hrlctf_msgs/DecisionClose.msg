# The planner closes decision number `decision` (one step of the 2D game).
std_msgs/Header header
uint32 decision
