<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ha_lab</name>
  <version>0.1.0</version>
  <description>The experiments around HA: the evaluation harness, the paper's baselines, the results tables, and the `ha` CLI with the runner that starts the three nodes.</description>
  <maintainer email="ha@example.org">HA developers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ha_msgs_py</exec_depend>
  <exec_depend>ha_sim_bridge</exec_depend>
  <exec_depend>ha_perception</exec_depend>
  <exec_depend>ha_planner</exec_depend>
  <!-- the recorder and `ha replay`: rosbag2 bags with MCAP storage (ha_lab.bag) -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- ha data export / import: LeRobot v3.0 datasets (parquet) -->
  <exec_depend>python3-pyarrow</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
