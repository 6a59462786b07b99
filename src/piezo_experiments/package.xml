<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piezo_experiments</name>
  <version>0.2.0</version>
  <description>The paper's experiments through the node graph (piezo-experiment: run, demo, frf, hysteresis, table3, report, identify, ilc, calibrate-*), their figures, and the benchmarks. Nothing imports this package.</description>
  <maintainer email="maintainers@piezo-positioning.org">Piezo positioning maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>piezo_msgs</exec_depend>
  <exec_depend>piezo_model</exec_depend>
  <exec_depend>piezo_feedforward</exec_depend>
  <exec_depend>piezo_charge_amp</exec_depend>
  <exec_depend>piezo_plant_sim</exec_depend>
  <exec_depend>piezo_bringup</exec_depend>
  <exec_depend>piezo_daq</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-threadpoolctl</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
