<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>collision_detector</name>
  <version>0.1.0</version>
  <description>
    Model-based collision detection for a serial manipulator standing on a
    six-axis force/torque sensor under its base: subtracts the load the moving
    robot itself puts on the sensor (gravity and inertia, Pinocchio RNEA),
    detects contacts anywhere on the robot from what remains, and estimates the
    contact point from M = P x F.
  </description>
  <maintainer email="maintainers@users.noreply.example.com">collision_detector maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- The offline tools read bags with rosbags and limit BLAS threads with threadpoolctl,
       for which rosdep has no key: pip install rosbags==0.11.9 and
       pip install threadpoolctl==3.8.0 (scripts/requirements.txt). -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>example-robot-data</test_depend>
  <test_depend>builtin_interfaces</test_depend>
  <test_depend>trajectory_msgs</test_depend>
  <test_depend>rosgraph_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
