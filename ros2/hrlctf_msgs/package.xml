<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hrlctf_msgs</name>
  <version>0.1.0</version>
  <description>Messages of the hrlctf capture-the-flag node graph: waypoints and their acknowledgements, robot
    status, the game's map, snapshots, events and outcome, the decision handshake, actuator commands and node
    heartbeats. The .msg files are the ones the hrlctf Python package reads (msg/ links to them).</description>
  <maintainer email="hrlctf@users.noreply.github.com">hrlctf developers</maintainer>
  <license>MIT</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
