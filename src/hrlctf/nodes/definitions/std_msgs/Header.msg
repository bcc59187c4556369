# ROS 2 std_msgs/msg/Header (the standard definition).
builtin_interfaces/Time stamp
string frame_id
