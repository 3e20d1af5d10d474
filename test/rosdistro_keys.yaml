# The rosdistro entries the keys of package.xml resolve through, trimmed to what test_rosdep.py reads (from
# github.com/ros/rosdistro; the tests cannot reach it). Update from the files at the commits named when a key
# is added to package.xml.
rosdep_python_yaml:
  source: ros/rosdistro rosdep/python.yaml @ 000730dc5f916eb05b15d3f183bd1c17bf1b4722
  keys:  # key -> its debian and ubuntu lines, verbatim
    python3-numpy: {debian: [python3-numpy], ubuntu: [python3-numpy]}
    python3-scipy: {debian: [python3-scipy], ubuntu: [python3-scipy]}
    python3-opencv: {debian: [python3-opencv], ubuntu: [python3-opencv]}
    python3-tqdm: {debian: [python3-tqdm], ubuntu: {'*': [python3-tqdm], xenial: null}}
    python3-matplotlib: {debian: [python3-matplotlib], ubuntu: [python3-matplotlib]}
    python3-sklearn: {debian: [python3-sklearn], ubuntu: [python3-sklearn]}
    python3-yaml: {debian: [python3-yaml], ubuntu: [python3-yaml]}
    python3-pytest: {debian: [python3-pytest], ubuntu: [python3-pytest]}
  absent:  # looked for and not defined there (so these come from pip: requirements.txt)
    - python3-zstandard
    - python3-zstd
    - python3-rosbags-pip
    - python3-mcap-pip
    - python3-kornia-pip
jazzy_distribution_yaml:
  source: ros/rosdistro jazzy/distribution.yaml @ 0006cdad667d515a8328dae16964acbaf8fe1ad7
  packages:  # package -> the repository that releases it, and the release version
    rclpy: [rclpy, 7.1.6-1]
    rcl_interfaces: [rcl_interfaces, 2.0.3-1]
    lifecycle_msgs: [rcl_interfaces, 2.0.3-1]
    rosgraph_msgs: [rcl_interfaces, 2.0.3-1]
    std_msgs: [common_interfaces, 5.3.6-1]
    std_srvs: [common_interfaces, 5.3.6-1]
    sensor_msgs: [common_interfaces, 5.3.6-1]
    geometry_msgs: [common_interfaces, 5.3.6-1]
    diagnostic_msgs: [common_interfaces, 5.3.6-1]
    nav_msgs: [common_interfaces, 5.3.6-1]
    tf2_msgs: [geometry2, 0.36.16-1]
    launch: [launch, 3.4.9-1]
    launch_ros: [launch_ros, 0.26.10-1]
    ament_index_python: [ament_index, 1.8.1-1]
