cmake_minimum_required(VERSION 3.21)
project(ftc_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

# The ROS 2 wheels on PyPI export *__rosidl_generator_py targets whose
# INTERFACE_INCLUDE_DIRECTORIES name paths of the machine the wheels were
# built on. CMake refuses imported targets with non-existent include paths
# once they are linked, so drop those entries. Harmless on a regular ROS
# install, where every path exists.
function(ftc_msgs_prune_missing_includes)
  get_property(_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(_t IN LISTS _targets)
    get_target_property(_dirs ${_t} INTERFACE_INCLUDE_DIRECTORIES)
    if(_dirs)
      set(_kept "")
      foreach(_d IN LISTS _dirs)
        if(_d MATCHES "^\\$<" OR EXISTS "${_d}")
          list(APPEND _kept "${_d}")
        endif()
      endforeach()
      set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
    endif()
  endforeach()
endfunction()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PlantState.msg"
  "msg/ReferenceState.msg"
  "msg/ActuatorCommand.msg"
  "msg/FailureEvent.msg"
  "msg/FailureState.msg"
  "msg/ControllerStatus.msg"
  "msg/MeasuredState.msg"
  "msg/Checkpoint.msg"
  "srv/InjectFailure.srv"
  "srv/ClearFailures.srv"
  "srv/ListActuators.srv"
  DEPENDENCIES std_msgs builtin_interfaces
)

# after rosidl_generate_interfaces: it imports the dependencies' targets
ftc_msgs_prune_missing_includes()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
