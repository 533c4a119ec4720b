"""ROS nodes: the 2D SLAM, the 2D localization and MIM_SLAM on live topics (``icpslam ros ...``, docs/ros.md).

Layers inside: :mod:`~icpslam.ros.core` feeds the pipelines message by message in icpslam's own types (no ROS
import), :mod:`~icpslam.ros.messages` converts ROS 1 messages to and from those types, :mod:`~icpslam.ros.params`
maps the typed configs onto ROS parameters, :mod:`~icpslam.ros.ros1` is the rospy wiring. A ROS 2 adapter would
add its own wiring and message classes beside ``ros1``; the core, the parameters and the conversions stay.
"""
