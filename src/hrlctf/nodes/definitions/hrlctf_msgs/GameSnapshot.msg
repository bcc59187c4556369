# The dynamic part of a game after a decision closed (latched: reliable, transient-local): with FieldMap it
# rebuilds the game's state, the random stream included (the engine resolves move conflicts with it).
std_msgs/Header header
uint32 decision
int32 t              # steps played
int16[] pos          # (row, col) of every unit, flattened
bool[] alive
bool done
int8 winner          # -1 running, 0 blue, 1 red, 2 draw
int8 reason
uint64 rng
int64 episode
