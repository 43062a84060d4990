# A 7-DOF arm for collision_detector, Panda-like, modified D-H. Units SI (REP-103).
#
# What this is: a third test robot (seven joints, the modified D-H convention, a redundant
# arm), used by the benchmarks for the cost against the number of joints. It is NOT a
# calibrated Franka Panda model and its numbers are illustrative:
# - D-H table (a, d, alpha, modified convention): Franka Emika's published Panda values.
# - Link masses and centres of mass: of the order of published identifications of the
#   Panda, rounded; each centre of mass in its link's D-H frame {i}; not checked.
# - Inertias: MADE UP. Plausible magnitudes for links of these masses and sizes, positive
#   definite, principal moments satisfying the triangle inequality.
# - Base part and the sensor pose (offset and turned a little) are invented.
/**:
  ros__parameters:
    joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5,
                  panda_joint6, panda_joint7]
    dh:
      convention: modified
      a: [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088]
      alpha: [0.0, -1.5707963267948966, 1.5707963267948966, 1.5707963267948966,
              -1.5707963267948966, 1.5707963267948966, 1.5707963267948966]
      d: [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0]
      theta_offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    links:
      mass: [4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74]
      com: [0.0039, 0.0021, -0.0476,
            -0.0031, -0.0287, 0.0035,
            0.0275, 0.0393, -0.0665,
            -0.0532, 0.1044, 0.0275,
            -0.0120, 0.0411, -0.0384,
            0.0601, -0.0141, -0.0105,
            0.0105, -0.0043, 0.0616]
      # ixx, ixy, ixz, iyy, iyz, izz per link, kg m^2 (made up, see above)
      inertia: [0.0250, 0.0, 0.0, 0.0250, 0.0, 0.0100,
                0.0040, 0.0, 0.0, 0.0030, 0.0, 0.0040,
                0.0200, 0.0, 0.0, 0.0200, 0.0, 0.0080,
                0.0250, 0.0, 0.0, 0.0200, 0.0, 0.0120,
                0.0100, 0.0, 0.0, 0.0090, 0.0, 0.0030,
                0.0040, 0.0, 0.0, 0.0040, 0.0, 0.0050,
                0.0010, 0.0, 0.0, 0.0010, 0.0, 0.0010]
    base:
      mass: 3.0
      com: [0.0, 0.0, 0.04]
    gravity: [0.0, 0.0, -9.80665]
    sensor:
      position: [0.0, 0.01, -0.02]
      rpy: [0.0, 0.05, 0.2]
      frame_id: ''
    skeleton:
      tip: [0.0, 0.0, 0.107]
    detection:
      force_threshold: [0.4923, 0.4923, 0.4923]
      torque_threshold: [0.05, 0.05, 0.05]
    localization:
      method: least_squares
    joint_state_timeout: 0.05
    fail_safe: true
