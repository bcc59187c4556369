cmake_minimum_required(VERSION 3.8)
project(hrlctf_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/DecisionClose.msg"
  "msg/DecisionResult.msg"
  "msg/Disable.msg"
  "msg/Fault.msg"
  "msg/FieldMap.msg"
  "msg/GameEvent.msg"
  "msg/GameSnapshot.msg"
  "msg/Heartbeat.msg"
  "msg/Lockstep.msg"
  "msg/NodeStatus.msg"
  "msg/Outcome.msg"
  "msg/RobotSensors.msg"
  "msg/RobotStatus.msg"
  "msg/ThrustSetpoint.msg"
  "msg/Waypoint.msg"
  "msg/WaypointAck.msg"
  "msg/WheelCommand.msg"
  DEPENDENCIES builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
