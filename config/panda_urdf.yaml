# The Franka Emika Panda from its URDF, on a base force/torque sensor, for collision_detector.
# Units SI (REP-103).
#
# The robot model comes from config/panda.urdf: example-robot-data's Panda (Apache-2.0,
# from franka_ros) with a link ft_sensor added above its root panda_link0 (see the file's
# header). Everything below ft_sensor loads the sensor: the base panda_link0, the seven
# arm links, the hand and its two fingers.
# - joint_names: the seven arm joints. The finger joints are not followed: finger 1 is held
#   at zero (closed), finger 2 mimics it; their 0.03 kg still load the sensor. A gripper
#   driver that publishes panda_finger_joint1 on joint_states can be followed by adding it.
# - The payload is given in panda_hand_tcp, the hand's tool centre point (0.1034 m past the
#   flange); payload.* can be set at run time when the hand picks something up.
# - The thresholds are the paper robot's; tune them for a real sensor
#   (tune_thresholds).
/**:
  ros__parameters:
    model:
      source: urdf
      urdf_file: package://collision_detector/config/panda.urdf
      sensor_link: ft_sensor
    joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5,
                  panda_joint6, panda_joint7]
    gravity: [0.0, 0.0, -9.80665]
    payload:
      frame: panda_hand_tcp
      mass: 0.0
      com: [0.0, 0.0, 0.0]
      inertia: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    sensor:
      frame_id: ''
    detection:
      force_threshold: [0.4923, 0.4923, 0.4923]
      torque_threshold: [0.05, 0.05, 0.05]
    localization:
      method: least_squares
    joint_state_timeout: 0.05
    fail_safe: true
