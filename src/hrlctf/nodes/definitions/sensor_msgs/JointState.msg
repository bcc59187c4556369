# ROS 2 sensor_msgs/msg/JointState (the standard definition).
std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
