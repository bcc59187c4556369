# The emulator tells a robot to stop for good: its unit died in the game.
std_msgs/Header header
string robot
string reason
