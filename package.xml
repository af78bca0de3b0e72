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

  <!-- the messages of msg/ (PhaseEstimate, PhaseChange, StatePrediction, PhasePlan), generated
       by rosidl in CMakeLists.txt into star_ros.msg; the Python code installed by CMake too -->
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>ament_cmake_python</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <depend>builtin_interfaces</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>

  <exec_depend>rclpy</exec_depend>
  <!-- rclpy.lifecycle (the managed estimator) -->
  <exec_depend>rcl_lifecycle</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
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
  <!-- from PyPI through rosdep's pip keys (no Debian package) -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-pybullet-pip</exec_depend>
  <!-- threadpoolctl (setup.py) has no rosdep key: optional, it only limits BLAS threads in EM -->

  <test_depend>ament_cmake_pytest</test_depend>
  <test_depend>python3-pytest</test_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
