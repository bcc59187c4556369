# The emulator's answer to DecisionClose: what the decision (one 2D step) produced.
std_msgs/Header header
uint32 decision
float32[2] team_reward
float32[] agent_reward
bool[] died
uint64[] killers      # bit k set: unit k was an enemy in range of the victim
int16[2] captured_by  # the unit that took blue's / red's flag, or -1
bool terminated
bool truncated
int32 t               # steps played after it
