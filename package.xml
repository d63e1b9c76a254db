<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>t1d_exercise_ap</name>
  <version>0.1.0</version>
  <description>
    In-silico test bench for artificial-pancreas algorithms when a person with type 1 diabetes
    exercises: the UVA/Padova model extended with a heart-rate driven exercise model (Jaloli and
    Cescon), a virtual patient, heart-rate publisher and AP controller as ROS 2 nodes, a batch
    simulator, a trial orchestrator and a rosbag2 recorder.
  </description>
  <maintainer email="t1d-exercise-ap@example.org">t1d_exercise_ap maintainers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-setproctitle</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
