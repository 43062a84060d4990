"""
Collision detection and contact-point localization from a six-axis F/T sensor at the base.

The numerical core (:mod:`robot`, :mod:`dynamics`, :mod:`joint_state`, :mod:`detection`,
:mod:`localization`, :mod:`pipeline`) imports no ROS; :mod:`params` and :mod:`node` are the
thin rclpy layer around it.
"""
