# ROS 2 geometry_msgs/msg/Twist (the standard definition).
Vector3 linear
Vector3 angular
