<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ha_perception</name>
  <version>0.1.0</version>
  <description>dSLATE: entities (identity z, state s) from pixels, and the perception node.</description>
  <maintainer email="ha@example.org">HA developers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ha_msgs_py</exec_depend>
  <!-- training/ only (ha train, its held-out metrics): the datasets and their ground truth;
       the node and the inference API never import it -->
  <exec_depend>ha_sim_bridge</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
