# What one robot's sensors read at a control period, from the simulator to the robot's controller (when the
# controller runs apart from the physics): the GPS position in the field frame (m, with the configured noise), the
# velocity, the IMU and, for a ground robot, the wheel encoders.
std_msgs/Header header
string robot
float64[3] position          # x east, y north, z up (m)
float64[3] velocity          # world frame (m/s)
float64[4] orientation       # quaternion w, x, y, z
float64[3] angular_velocity  # body rates (rad/s)
float64[] wheel_velocity     # left, right (rad/s); empty for a UAV
