# The lockstep clock between processes: the coordinator (the world's process) and the others.
# kind: "ready" (a process built its nodes; detail: JSON {"readers": {topic: count}, "timers": [[period, phase]]}),
# "expect" (detail: JSON {topic: readers in the whole graph}), "matched" (this process's writers see them all),
# "phase" (run the timers of `phase` due at `tick`, then report), "query" (drain, then report for `round`),
# "report" (`published` and `handled` messages so far), "stop" (the match is over; detail: why).
std_msgs/Header header
string kind
string process
uint64 tick
int16 phase
uint32 round
uint64 published
uint64 handled
string detail
