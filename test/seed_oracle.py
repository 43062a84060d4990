"""
Independent numpy transcription of the seed paper's Newton-Euler sensor compensation.

Test oracle only. It reads the flat parameter dict (as
``collision_detector.model.validation.load_params_file`` returns it) and shares nothing with
the code under test but the parameter names: no Pinocchio, no ``collision_detector``.

Outward recursion (the seed's equations, Craig's form), link i in its D-H frame {i}::

    w_i   = R^T w_{i-1} + dq_i z_i
    wd_i  = R^T wd_{i-1} + (R^T w_{i-1}) x dq_i z_i + ddq_i z_i
    vd_i  = R^T [vd_{i-1} + wd_{i-1} x p_i + w_{i-1} x (w_{i-1} x p_i)]     (modified)
    vd_i  = R^T vd_{i-1} + wd_i x p'_i + w_i x (w_i x p'_i),  p'_i = R^T p_i (standard)
    vdc_i = vd_i + wd_i x r_i + w_i x (w_i x r_i)

where R = {i-1}_R_{i}, p_i the origin of {i} in {i-1}, r_i the centre of mass in {i}, and
z_i the joint's axis in frame {i}: (0, 0, 1) in the modified convention, z_{i-1} expressed
in {i} in the standard one (whose frame {i} sits at the far end of link i, so the offset
p_i turns with link i, not with link i-1). Gravity enters as a base acceleration
vd_0 = -g. Inward recursion, f_i and n_i the force and moment (about the origin of {i})
that link i-1 exerts on link i, in {i}::

    F_i = m_i vdc_i,   N_i = I_i wd_i + w_i x I_i w_i
    f_i = R_{i+1} f_{i+1} + F_i
    n_i = N_i + R_{i+1} n_{i+1} + r_i x F_i + p_{i+1} x R_{i+1} f_{i+1}

The sensor carries minus what the base exerts on link 1, plus the base part's weight, and
the seed's 6x6 matrix [[R, 0], [p^ R, R]] (R = S_R_0, p = S_p_0) takes it to the sensor.
"""

import math

import numpy as np

STANDARD_GRAVITY = 9.80665


def _rot_x(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _get(params, name, default):
    value = params.get(name)
    return default if value is None else value


def _model(params):
    """Unpack the flat parameter dict into plain numpy arrays."""
    n = len(params['joint_names'])
    model = {
        'n': n,
        'convention': _get(params, 'dh.convention', 'modified'),
        'a': np.asarray(params['dh.a'], dtype=float),
        'alpha': np.asarray(params['dh.alpha'], dtype=float),
        'd': np.asarray(params['dh.d'], dtype=float),
        'offset': np.asarray(_get(params, 'dh.theta_offset', [0.0] * n), dtype=float),
        'mass': np.asarray(params['links.mass'], dtype=float),
        'com': np.asarray(params['links.com'], dtype=float).reshape(n, 3),
        'base_mass': float(_get(params, 'base.mass', 0.0)),
        'base_com': np.asarray(_get(params, 'base.com', [0.0] * 3), dtype=float),
        'gravity': np.asarray(_get(params, 'gravity', [0.0, 0.0, -STANDARD_GRAVITY]),
                              dtype=float),
        'sensor_position': np.asarray(_get(params, 'sensor.position', [0.0] * 3), dtype=float),
        'sensor_rpy': np.asarray(_get(params, 'sensor.rpy', [0.0] * 3), dtype=float),
    }
    inertia = []
    for ixx, ixy, ixz, iyy, iyz, izz in np.asarray(params['links.inertia'],
                                                   dtype=float).reshape(n, 6):
        inertia.append(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
    model['inertia'] = inertia
    return model


def link_transforms(params, q):
    """
    Rotation, offset and joint axis of each D-H link transform.

    Parameters
    ----------
    params : dict
        Flat parameter dict.
    q : array_like
        (n,) joint positions, rad.

    Returns
    -------
    list of tuple
        Per link i: (R, p, z) with R = {i-1}_R_{i}, p the origin of {i} in {i-1}, z the
        joint's axis expressed in {i}.

    """
    model = _model(params)
    result = []
    for i in range(model['n']):
        theta = model['offset'][i] + q[i]
        a, alpha, d = model['a'][i], model['alpha'][i], model['d'][i]
        if model['convention'] == 'modified':
            # Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i): the seed's matrix.
            rotation = _rot_x(alpha) @ _rot_z(theta)
            offset = np.array([a, -d * math.sin(alpha), d * math.cos(alpha)])
            axis = np.array([0.0, 0.0, 1.0])
        elif model['convention'] == 'standard':
            # Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i); joint i turns about z_{i-1}.
            rotation = _rot_z(theta) @ _rot_x(alpha)
            offset = np.array([a * math.cos(theta), a * math.sin(theta), d])
            axis = rotation.T @ np.array([0.0, 0.0, 1.0])
        else:
            raise ValueError(f'unknown convention {model["convention"]!r}')
        result.append((rotation, offset, axis))
    return result


def base_wrench(params, q, dq, ddq):
    """
    Load of the robot (moving chain and base part) on the base, in frame {0}.

    Parameters
    ----------
    params : dict
        Flat parameter dict.
    q, dq, ddq : array_like
        (n,) joint positions (rad), velocities (rad/s), accelerations (rad/s^2).

    Returns
    -------
    numpy.ndarray
        (6,) force (N) and moment about the origin of {0} (N m), frame {0} axes.

    """
    model = _model(params)
    n = model['n']
    standard = model['convention'] == 'standard'
    transforms = link_transforms(params, q)

    w = np.zeros(3)
    wd = np.zeros(3)
    vd = -model['gravity']
    forces, moments = [], []
    for i in range(n):
        rotation, offset, axis = transforms[i]
        rt = rotation.T
        w_new = rt @ w + dq[i] * axis
        wd_new = rt @ wd + np.cross(rt @ w, dq[i] * axis) + ddq[i] * axis
        if standard:
            p = rt @ offset
            vd_new = rt @ vd + np.cross(wd_new, p) + np.cross(w_new, np.cross(w_new, p))
        else:
            vd_new = rt @ (vd + np.cross(wd, offset) + np.cross(w, np.cross(w, offset)))
        w, wd, vd = w_new, wd_new, vd_new
        r = model['com'][i]
        vdc = vd + np.cross(wd, r) + np.cross(w, np.cross(w, r))
        inertia = model['inertia'][i]
        forces.append(model['mass'][i] * vdc)
        moments.append(inertia @ wd + np.cross(w, inertia @ w))

    f = np.zeros(3)
    m = np.zeros(3)
    for i in reversed(range(n)):
        if i + 1 < n:
            rotation, offset, _ = transforms[i + 1]
            f_next = rotation @ f
            m_next = rotation @ m
            lever = offset
        else:
            f_next = np.zeros(3)
            m_next = np.zeros(3)
            lever = np.zeros(3)
        m = moments[i] + m_next + np.cross(model['com'][i], forces[i]) \
            + np.cross(lever, f_next)
        f = f_next + forces[i]

    # (f, m) is what the base exerts on link 1, about the origin of {1}, in {1}.
    rotation, offset, _ = transforms[0]
    f0 = rotation @ f
    m0 = rotation @ m + np.cross(offset, f0)
    weight = model['base_mass'] * model['gravity']
    return np.concatenate((-f0 + weight, -m0 + np.cross(model['base_com'], weight)))


def sensor_transform(params):
    """Return the seed's 6x6 matrix [[S_R_0, 0], [S_p_0^ S_R_0, S_R_0]] from the sensor pose."""
    model = _model(params)
    roll, pitch, yaw = model['sensor_rpy']
    base_rotation_sensor = _rot_z(yaw) @ _rot_y(pitch) @ _rot_x(roll)
    rotation = base_rotation_sensor.T
    position = -rotation @ model['sensor_position']
    matrix = np.zeros((6, 6))
    matrix[:3, :3] = rotation
    matrix[3:, :3] = _skew(position) @ rotation
    matrix[3:, 3:] = rotation
    return matrix


def seed_sensor_wrench(params, q, dq, ddq):
    """
    Load the robot puts on the sensor, in the sensor frame, moment about its origin.

    Parameters
    ----------
    params : dict
        Flat parameter dict.
    q, dq, ddq : array_like
        (n,) joint positions (rad), velocities (rad/s), accelerations (rad/s^2).

    Returns
    -------
    numpy.ndarray
        (6,) force (N) and moment (N m).

    """
    return sensor_transform(params) @ base_wrench(params, q, dq, ddq)
