<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piezo_model</name>
  <version>0.2.0</version>
  <description>The model of the piezo positioning rig, below every other package: linear dynamics (paper eq. 9, Tables 1-2), amplifiers (eqs. 1-5) and their limits, hysteresis, tube and sensor, the optimal inverse (eqs. 6-8), every node's parameter table as data, and builders from parameters to these objects. Pure Python: no rclpy.</description>
  <maintainer email="maintainers@piezo-positioning.org">Piezo positioning maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>piezo_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-control</exec_depend>
  <exec_depend>python3-numba</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
