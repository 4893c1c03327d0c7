cmake_minimum_required(VERSION 3.8)
project(twinfit_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AssemblySpec.msg"
  "msg/CellBounds.msg"
  "msg/GripperEvent.msg"
  "msg/IKSolution.msg"
  "msg/Plan.msg"
  "msg/PlanMetrics.msg"
  "srv/ComputeIK.srv"
  "srv/GetInfo.srv"
  "srv/PlanAssembly.srv"
  "srv/PlanFreeFlying.srv"
  "action/ExecutePlan.action"
  "action/SearchPlacement.action"
  DEPENDENCIES builtin_interfaces geometry_msgs trajectory_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
