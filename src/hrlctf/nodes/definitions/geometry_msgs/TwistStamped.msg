# ROS 2 geometry_msgs/msg/TwistStamped (the standard definition).
std_msgs/Header header
Twist twist
