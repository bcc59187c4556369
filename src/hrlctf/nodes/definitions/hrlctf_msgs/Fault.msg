# A problem a node noticed: "rejected", "corrupt", "timeout", "stalled", "unacked", "silent" (the planner's
# monitoring), "link" (a robot's controller heard nothing from the base and holds), "bad_message" (a node dropped
# a message it could not use; detail says why).
std_msgs/Header header
string robot
string kind
string detail
