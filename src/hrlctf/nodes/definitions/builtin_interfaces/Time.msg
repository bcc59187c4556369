# ROS 2 builtin_interfaces/msg/Time (the standard definition; hrlctf does not change it).
int32 sec
uint32 nanosec
