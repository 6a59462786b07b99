cmake_minimum_required(VERSION 3.8)
project(piezo_msgs)

find_package(ament_cmake REQUIRED)
find_package(ament_cmake_python REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

# ROS 2 from PyPI wheels only: their exported *__rosidl_generator_py targets carry the
# include directories of the machine the wheels were built on. Point any that do not
# exist here at this interpreter's Python and NumPy headers. On a regular ROS 2 install
# every path exists and this block changes nothing.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
foreach(_dep std_msgs builtin_interfaces)
  foreach(_target ${_dep}__rosidl_generator_py ${_dep}__rosidl_typesupport_c ${_dep}__rosidl_generator_c)
    if(TARGET ${_dep}::${_target})
      get_target_property(_dirs ${_dep}::${_target} INTERFACE_INCLUDE_DIRECTORIES)
      if(_dirs)
        set(_fixed "")
        set(_changed FALSE)
        foreach(_d IN LISTS _dirs)
          if(_d MATCHES "^\\$<" OR EXISTS "${_d}")
            list(APPEND _fixed "${_d}")
          else()
            set(_changed TRUE)
          endif()
        endforeach()
        if(_changed)
          list(APPEND _fixed ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
          list(REMOVE_DUPLICATES _fixed)
          set_target_properties(${_dep}::${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
          message(STATUS "piezo_msgs: repaired include directories of ${_dep}::${_target}")
        endif()
      endif()
    endif()
  endforeach()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Waveform.msg"
  "msg/TrackingReport.msg"
  "msg/DriveLimits.msg"
  "msg/TrajectoryInfo.msg"
  "msg/LearningState.msg"
  DEPENDENCIES std_msgs
)

# The block-stream contract (sequencing, intake, fades) as a plain Python package,
# so every node, and any DAQ driver that replaces the emulators, shares one implementation.
ament_python_install_package(piezo_waveform PACKAGE_DIR python/piezo_waveform)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
