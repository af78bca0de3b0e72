cmake_minimum_required(VERSION 3.16)
project(star_ros_interfaces C CXX)

# Messages only: rosidl generates and compiles the C, C++ and Python type support (hence C and
# CXX above); no source of ours is compiled.
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PhaseEstimate.msg"
  "msg/PhaseChange.msg"
  "msg/StatePrediction.msg"
  "msg/PhasePlan.msg"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
