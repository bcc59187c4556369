# The lockstep clock between processes: the coordinator (the world's process) and the others.
# kind: "ready" (a process built its nodes; detail: JSON {"readers": {topic: count}, "timers": [[period, phase]]}),
# "expect" (detail: JSON {topic: readers in the whole graph}), "matched" (this process's writers see them all),
# "phase" (the first wave of a phase: deliver what was sent before the wave, run the timers of `phase` due at
# `tick`, then report for `round`), "wave" (deliver what was sent before the wave, then report for `round`); a
# wave's stamp is its header stamp, and what a process sends in it carries that stamp as its source timestamp;
# "report" (`published` and `handled` messages so far), "alive" (a heartbeat; detail "coordinator" from the
# coordinator), "realtime" (the realtime clock starts), "stop" (the match is over; detail: why).
std_msgs/Header header
string kind
string process
uint64 tick
int16 phase
uint32 round
uint64 published
uint64 handled
string detail
