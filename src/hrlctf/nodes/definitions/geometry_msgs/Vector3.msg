# ROS 2 geometry_msgs/msg/Vector3 (the standard definition).
float64 x
float64 y
float64 z
