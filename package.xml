<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>serl_ros</name>
  <!-- Keep in step with setup.py and serl_ros/__init__.py (test/test_package_build.py checks it). -->
  <version>0.1.0</version>
  <description>
    SERL-OS-EF (evolutionary reinforcement learning with TD3, operator selection and experience
    filtering) as a ROS 2 system: one rclpy node per part, talking over topics and services only.
  </description>
  <maintainer email="serl_ros@example.com">serl_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages (on these machines they come from PyPI: ros-jazzy-rclpy, ros-jazzy-common-interfaces). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <!-- System Python packages (rosdep keys). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-jsonschema</exec_depend>

  <!-- pip-only packages. The exact pins of every Python dependency live in requirements.txt and are
       installed with pip (scripts/setup.sh does it): torch, gymnasium[mujoco], mujoco, gymnasium-robotics,
       fastjsonschema (the compiled message checks of serl_ros/codec.py).
       python3-pytorch-pip is the rosdep key for torch. gymnasium, mujoco, gymnasium-robotics and fastjsonschema have no
       rosdep key this package can rely on, so they are not listed here: after `rosdep install`, also run
       `pip install -r requirements.txt`. -->
  <exec_depend>python3-pytorch-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
