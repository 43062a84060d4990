"""
Collision detection and contact-point localization from a six-axis F/T sensor at the base.

The layout follows the data flow: :mod:`.model` describes the robot and its dynamics
(Pinocchio); the ROS-free core at the top level (:mod:`.config`, :mod:`.joint_state`,
:mod:`.prediction`, :mod:`.detection`, :mod:`.localization`, :mod:`.settled`, :mod:`.tare`,
:mod:`.pipeline`) turns samples into decisions; :mod:`.ros` is the thin rclpy layer around
it, :mod:`.tools` the offline tools' entry points and :mod:`.sim` the simulated robot cell.
Imports go one way: ros -> core -> model, tools -> core -> model.
"""
