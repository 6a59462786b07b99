<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piezo_daq</name>
  <version>0.2.0</version>
  <description>NI-DAQmx driver for the piezo tube (one hardware-timed AO task, one AI task on its clock) as a lifecycle node, and an NI-DAQmx device emulator that serves NI's gRPC protocol with our amplifier and tube behind each AO channel.</description>
  <maintainer email="maintainers@piezo-positioning.org">Piezo positioning maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>piezo_msgs</exec_depend>
  <exec_depend>piezo_model</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- Not packaged for Ubuntu/ROS (no rosdep keys): pip install "nidaqmx[grpc]==1.7.0"
       (pulls grpcio and protobuf; pinned in the workspace's requirements.txt). The local
       NI-DAQmx driver itself comes from NI. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
