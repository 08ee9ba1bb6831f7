<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>regrasp_cell</name>
  <version>0.1.0</version>
  <description>Autonomous grasp data-collection cells: simulated drivers, perception, trial runners,
    model servers and MCAP recording for four published grasping methods.</description>
  <maintainer email="engineering@regrasp-cell.dev">Regrasp Cell Engineering</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 packages -->
  <depend>rclpy</depend>
  <depend>regrasp_cell_interfaces</depend>
  <depend>builtin_interfaces</depend>
  <depend>rcl_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>std_srvs</depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>unique_identifier_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- Python libraries by their rosdep keys (rosdep/python.yaml); `rosdep install` takes the
       -pip keys from the package index -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-pybullet-pip</exec_depend>
  <exec_depend>python3-open3d-pip</exec_depend>
  <exec_depend>python3-statsmodels</exec_depend>
  <!-- rosbags, mcap, mcap-ros2-support, threadpoolctl, ray, foxglove-sdk and numba have no rosdep
       key: install them with `pip install -r requirements.txt` (the pinned pip path of every
       dependency) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
