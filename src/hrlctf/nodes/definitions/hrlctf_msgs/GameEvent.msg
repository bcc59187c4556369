# Something that happened in the game. kind: "cell" (a robot was localised onto a new cell), "kill" (a robot
# died; detail names the enemies in range), "capture" (a robot took a flag), "end" (detail: winner and reason).
string KIND_CELL = "cell"
string KIND_KILL = "kill"
string KIND_CAPTURE = "capture"
string KIND_END = "end"
std_msgs/Header header
string kind
string robot
int16 row -1
int16 col -1
string detail
