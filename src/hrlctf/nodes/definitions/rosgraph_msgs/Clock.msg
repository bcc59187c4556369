# ROS 2 rosgraph_msgs/msg/Clock (the standard definition).
builtin_interfaces/Time clock
