cmake_minimum_required(VERSION 3.8)
project(regrasp_cell_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)

file(GLOB _msgs RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} msg/*.msg)
file(GLOB _srvs RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} srv/*.srv)
file(GLOB _actions RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} action/*.action)
list(SORT _msgs)
list(SORT _srvs)
list(SORT _actions)

# The Python nodes and the ROS 2 command-line tools use the Python message classes, their C type
# supports and the interface files under share/; the C++ type supports serve only C++ nodes. The
# venv setup (tools/build-interfaces.sh) skips them, a ROS install builds everything.
option(PYTHON_TYPESUPPORTS_ONLY "generate no C++ type supports (C and Python ones only)" OFF)
if(PYTHON_TYPESUPPORTS_ONLY)
  list(FILTER AMENT_EXTENSIONS_rosidl_generate_idl_interfaces EXCLUDE REGEX
    "^rosidl_typesupport_(fastrtps_|introspection_)?cpp:")
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  ${_msgs} ${_srvs} ${_actions}
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs sensor_msgs
)

# The ROS 2 wheels on PyPI export message targets whose include directories name paths of the
# machine the wheels were built on; CMake refuses such targets. Drop the include directories that
# do not exist here (generator expressions are kept). On a normal ROS install every path exists,
# so this changes nothing there.
get_directory_property(_imported_targets IMPORTED_TARGETS)
foreach(_target IN LISTS _imported_targets)
  get_target_property(_includes ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(_includes)
    set(_kept "")
    foreach(_dir IN LISTS _includes)
      if(_dir MATCHES "^\\$<" OR EXISTS "${_dir}")
        list(APPEND _kept "${_dir}")
      endif()
    endforeach()
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
