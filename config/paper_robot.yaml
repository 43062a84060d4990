# The 3-DOF robot of the seed paper ("Collision Point Detection Using Six-Axis Force
# Sensor", Table 1), for collision_detector. Units SI (REP-103).
#
# Where this file departs from the seed, and why:
# - D-H table: the seed gives none. Joint 1 is vertical through the sensor, joint 2 sits
#   0.26 m above it, link 2 is 0.16937 m long (twice its centre of mass, 84.685 mm) and
#   link 3 0.209368 m (twice 104.684 mm) along its x axis. At the seed's pose
#   theta = (-pi/6, -pi/6, -pi/4) the arm rises and its tip lies about 0.58 m from the sensor,
#   near the seed's farthest point (598.61 mm).
# - Link numbering: the seed's link 0 (1.598 kg) is the base part between the sensor and
#   joint 1 (base.*); its links 1-3 are our links 1-3. Link 1's centre of mass (70.024 mm
#   above the base part in the seed) is given here in frame {1}, 0.26 m up: z = -0.069976 m.
# - Inertia: the seed's I_2, I_3, I_4 (for links 1-3) are read as products of inertia the way
#   CAD tools list them, so the tensor's off-diagonal entries are their negatives: taken as
#   tensor entries, I_3 and I_4 break the triangle inequality; negated, all three are
#   slender-rod-like and physical. I_4 is not symmetric in the seed (-292.363 above the
#   diagonal, -192.163 below); its upper triangle is used. The seed gives no unit: the values
#   are scaled by 1e-5 kg m^2, at which the moments fit links of these masses and lengths (at
#   1e-6 they are too small for any link spanning its joints).
# - Torque threshold: the seed gives only delta_f = 0.4923 N; delta_m = 0.05 N m is ours.
/**:
  ros__parameters:
    joint_names: [joint1, joint2, joint3]
    dh:
      convention: modified
      a: [0.0, 0.0, 0.16937]
      alpha: [0.0, -1.5707963267948966, 0.0]
      d: [0.26, 0.0, 0.0]
      theta_offset: [0.0, 0.0, 0.0]
    links:
      mass: [1.686, 2.489, 3.201]
      com: [0.0, 0.0, -0.069976,
            0.084685, 0.0, 0.0,
            0.104684, 0.0, 0.0]
      # ixx, ixy, ixz, iyy, iyz, izz per link, kg m^2
      inertia: [390.122e-5, 0.0, 0.164e-5, 2.137e-5, 0.0, 391.366e-5,
                402.110e-5, -515.403e-5, 89.144e-5, 700.313e-5, 66.861e-5, 1077.722e-5,
                123.919e-5, 292.363e-5, 103.181e-5, 809.897e-5, -37.927e-5, 905.914e-5]
    base:
      mass: 1.598
      com: [0.0, 0.0, 0.06]
    skeleton:
      # Approximate radius of the base part and of links 1-3 around their skeletons, m:
      # places a contact the frames cannot fix (a steady push on a still robot) on the
      # surface. The seed gives no geometry; 40 mm is the simulated cell's link radius.
      radius: [0.04, 0.04, 0.04, 0.04]
    gravity: [0.0, 0.0, -9.80665]
    sensor:
      position: [0.0, 0.0, 0.0]
      rpy: [0.0, 0.0, 0.0]
      frame_id: ''
    detection:
      force_threshold: [0.4923, 0.4923, 0.4923]
      torque_threshold: [0.05, 0.05, 0.05]
    localization:
      method: least_squares
    joint_state_timeout: 0.05
    fail_safe: true
