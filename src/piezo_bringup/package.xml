<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piezo_bringup</name>
  <version>0.2.0</version>
  <description>The run layer of the piezo positioning stack: graph description, launch file, launcher, tracking monitor, rosbag2 recorder, relay, analysis of recorded runs.</description>
  <maintainer email="maintainers@piezo-positioning.org">Piezo positioning maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>piezo_msgs</exec_depend>
  <exec_depend>piezo_model</exec_depend>
  <exec_depend>piezo_feedforward</exec_depend>
  <exec_depend>piezo_charge_amp</exec_depend>
  <exec_depend>piezo_plant_sim</exec_depend>
  <!-- hardware:=daq starts piezo_daq's daq_driver (which needs nidaqmx, installed by pip); with
       card_rate follow the run layer asks the card its rate through piezo_daq.rate_probe first. -->
  <exec_depend>piezo_daq</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-rosbags</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
