# A problem a node noticed: "rejected", "corrupt", "timeout", "stalled" (the planner's monitoring), "bad_message"
# (a node dropped a message it could not use; detail says why).
std_msgs/Header header
string robot
string kind
string detail
