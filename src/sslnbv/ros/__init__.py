"""sslnbv over ROS 1: a simulated robot node, a planner node and the message conversions.

- :mod:`sslnbv.ros.convert`: PointCloud2, TransformStamped, Pose, CameraInfo and depth
  images to and from arrays and :class:`~sslnbv.geometry.pose.Pose` (no ROS needed; also
  what ``examples/ros2_node.py`` uses);
- :mod:`sslnbv.ros.driver`: the sensor protocol over topics and TF
  (``--sensor sslnbv.ros.driver:make_sensor``);
- :mod:`sslnbv.ros.sim`: ``sslnbv ros-sim``, an arm with a RealSense-like camera;
- :mod:`sslnbv.ros.node`: ``sslnbv ros-node``, cycles and online training on a robot;
- :mod:`sslnbv.ros.transport`: the cost of one view on the wire (``ros_transport_s``).

Only this package imports rospy, and only when a node starts: without ROS 1 that fails
with one line naming the packages to install (:mod:`sslnbv.ros.runtime`, which also says
how the project's interpreter finds Debian's ROS). See docs/robot.md.
"""
