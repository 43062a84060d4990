# A 6-DOF arm for collision_detector, UR5e-like, standard D-H. Units SI (REP-103).
#
# What this is: a second, bigger test robot (six joints, standard D-H convention, a sensor
# that is offset from and rotated against frame {0}). It is NOT a calibrated UR5e model and
# its numbers are illustrative:
# - D-H table (a, d, alpha) and link masses: Universal Robots' published UR5e values.
# - Centres of mass: UR's published UR5e dynamics parameters as we recall them, each in its
#   link's D-H frame {i}; not checked against a datasheet.
# - Inertias: MADE UP. Plausible magnitudes for links of these masses and sizes, positive
#   definite, principal moments satisfying the triangle inequality; small products of
#   inertia are there on purpose (they exercise the off-diagonal terms).
# - Base part (4.0 kg at 0.05 m) and the sensor pose (offset a few cm and turned by a few
#   degrees about all three axes) are invented, to exercise the sensor transform.
/**:
  ros__parameters:
    joint_names: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint,
                  wrist_1_joint, wrist_2_joint, wrist_3_joint]
    dh:
      convention: standard
      a: [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
      alpha: [1.5707963267948966, 0.0, 0.0, 1.5707963267948966, -1.5707963267948966, 0.0]
      d: [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
      theta_offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    links:
      mass: [3.761, 8.058, 2.846, 1.37, 1.3, 0.365]
      com: [0.0, -0.02561, 0.00193,
            0.2125, 0.0, 0.11336,
            0.15, 0.0, 0.0265,
            0.0, -0.0018, 0.01634,
            0.0, 0.0018, 0.01634,
            0.0, 0.0, -0.001159]
      # ixx, ixy, ixz, iyy, iyz, izz per link, kg m^2 (made up, see above)
      inertia: [0.0084, 0.0, 0.0, 0.0064, 0.0004, 0.0084,
                0.0151, 0.0, 0.0025, 0.1340, 0.0, 0.1330,
                0.0041, 0.0006, 0.0, 0.0412, 0.0, 0.0405,
                0.0020, 0.0, 0.0, 0.0017, 0.0001, 0.0020,
                0.0019, 0.0, 0.0, 0.0019, -0.0001, 0.0016,
                0.00026, 0.0, 0.0, 0.00026, 0.0, 0.00040]
    base:
      mass: 4.0
      com: [0.0, 0.0, 0.05]
    gravity: [0.0, 0.0, -9.80665]
    sensor:
      position: [0.01, -0.02, -0.03]
      rpy: [0.1, -0.05, 0.3]
      frame_id: ''
    detection:
      force_threshold: [0.4923, 0.4923, 0.4923]
      torque_threshold: [0.05, 0.05, 0.05]
    localization:
      method: least_squares
    joint_state_timeout: 0.05
    fail_safe: true
