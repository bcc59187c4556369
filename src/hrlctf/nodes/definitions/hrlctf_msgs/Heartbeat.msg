# The base tells a robot it is still there (the planner, at sim.heartbeat_rate_hz). A robot that hears nothing from
# the base for sim.link_timeout holds its position until the next waypoint.
std_msgs/Header header
string robot
uint32 epoch       # the planner's epoch (a restarted planner takes a new one)
