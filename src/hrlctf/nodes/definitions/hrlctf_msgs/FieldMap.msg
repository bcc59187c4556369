# The static part of a game: the field, its map and the units (latched: reliable, transient-local).
# Arrays are row-major over the height x width grid; unit arrays are in the game's unit order.
std_msgs/Header header
uint16 height
uint16 width
float64 cell_size    # metres per cell
float64 origin_x     # world x (m, east) of the field's west edge
float64 origin_y     # world y (m, north) of the field's south edge
float64 lat0         # latitude (degrees) of world (0, 0)
float64 lon0         # longitude (degrees) of world (0, 0)
int32 map_id
uint8[] obstacles
int8[] territory     # 0 blue, 1 red, 2 neutral
int16[4] flags       # blue flag (row, col), red flag (row, col)
string[] robots      # the robot of each unit
int8[] team          # 0 blue, 1 red
bool[] is_air
int8[] speed
int8[] period
float32[] strength
float32[] strength_bias
float32[] vision
float32[] attack_range
