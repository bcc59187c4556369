# A node's heartbeat and its warnings. state: "starting", "ready", "running", "done", "failed".
std_msgs/Header header
string node
string state
uint64 received
uint64 dropped
string warning
