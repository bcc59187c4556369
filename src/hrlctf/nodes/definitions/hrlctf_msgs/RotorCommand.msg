# Rotor thrusts (N) for one UAV, rotors 1-4.
std_msgs/Header header
string robot
float64[4] thrust
