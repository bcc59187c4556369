# The planner tells one robot where to go: world (x, y, z) metres (east, north, up; z = 0 for ground robots),
# the centre of grid cell (row, col). header.stamp: when it was sent (sim time); header.frame_id: "field".
std_msgs/Header header
string robot
uint32 epoch  # the planner's run: a restarted planner starts a new epoch
uint32 seq    # numbers this robot's waypoints within the epoch
float64 x
float64 y
float64 z
int16 row
int16 col
