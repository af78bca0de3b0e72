<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>star_ros</name>
  <version>0.1.0</version>
  <description>
    STAR: learning the phases of contact-rich manipulation as hidden states of an
    autoregressive HMM with state-dependent transitions (Kroemer et al.). Online phase
    estimator node, EM trainer on rosbag2 bags, recorder and a pybullet simulator.
  </description>
  <maintainer email="star_ros@example.org">star_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- the messages on phase, phase/change, predicted_state (interfaces/star_ros_interfaces) -->
  <depend>star_ros_interfaces</depend>

  <exec_depend>rclpy</exec_depend>
  <!-- rclpy.lifecycle (the managed estimator) -->
  <exec_depend>rcl_lifecycle</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- the launch files in launch/ (ros2 launch star_ros ...) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-threadpoolctl</exec_depend>
  <!-- Not in rosdep's default keys: installed from PyPI (see README). -->
  <!-- rosbags, pybullet -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
