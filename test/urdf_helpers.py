"""
URDFs written from D-H parameters, for tests that compare the two sources of a robot model.

The D-H transforms are transcribed here from the contract's definitions (not taken from the
code under test), so a URDF built with them describes the same robot as the params.
"""

import math
from pathlib import Path
import xml.etree.ElementTree as ElementTree

import numpy as np
import pinocchio as pin
from test_dynamics import _rx, _rz, _trans

G = 9.80665


def translation(x, y, z):
    """(4, 4) translation by x, y, z (m)."""
    return _trans(x, y, z)


def rpy_to_matrix(rpy):
    """Rotation of URDF roll, pitch, yaw: Rz(yaw) Ry(pitch) Rx(roll)."""
    return pin.rpy.rpyToMatrix(*[float(v) for v in rpy])


def origin(matrix) -> str:
    """Write a (4, 4) pose as a URDF <origin> element."""
    xyz = ' '.join(f'{v:.17g}' for v in matrix[:3, 3])
    rpy = ' '.join(f'{v:.17g}' for v in pin.rpy.matrixToRpy(matrix[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def inertial(mass, com, tensor, rotation=np.eye(3)) -> str:
    """Write a URDF <inertial>, the tensor (link axes) in a frame turned by ``rotation``."""
    frame = np.eye(4)
    frame[:3, :3] = rotation
    frame[:3, 3] = com
    local = rotation.T @ np.asarray(tensor) @ rotation
    return (f'<inertial>{origin(frame)}<mass value="{mass:.17g}"/>'
            f'<inertia ixx="{local[0, 0]:.17g}" ixy="{local[0, 1]:.17g}" '
            f'ixz="{local[0, 2]:.17g}" iyy="{local[1, 1]:.17g}" iyz="{local[1, 2]:.17g}" '
            f'izz="{local[2, 2]:.17g}"/></inertial>')


def tensor(values):
    ixx, ixy, ixz, iyy, iyz, izz = values
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def joint(name, kind, parent, child, pose, axis='0 0 1', extra='') -> str:
    limit = '<limit lower="-6.3" upper="6.3" effort="100" velocity="10"/>' \
        if kind in ('revolute', 'prismatic') else ''
    axis_xml = f'<axis xyz="{axis}"/>' if kind != 'fixed' else ''
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/>{origin(pose)}{axis_xml}{limit}{extra}</joint>')


def dh_urdf(params, world_M_sensor=np.eye(4), seed=0):
    """
    Write the robot of a D-H params dict as a URDF rooted at ``world``.

    world -> ft_sensor (fixed, ``world_M_sensor``) -> base_link = D-H frame {0} (fixed, the
    inverse of the sensor pose in {0}; carries base.*) -> the moving links. Modified
    convention: link i is D-H frame {i}, its inertial written with a random rpy. Standard:
    link i is D-H frame {i-1} turned by theta_i (where the joint axis is z), its inertial on
    a fixed child ``dh_i``, D-H frame {i}. A second arm hangs from ``world`` beside the sensor
    (it must not load it). Joints alternate continuous / revolute.

    Returns
    -------
    str
        The URDF.
    numpy.ndarray
        (3,) gravity in the world frame.

    """
    rng = np.random.default_rng(seed)
    n = len(params['joint_names'])
    a, alpha, d = params['dh.a'], params['dh.alpha'], params['dh.d']
    offsets = params.get('dh.theta_offset') or [0.0] * n
    masses, coms = params['links.mass'], np.reshape(params['links.com'], (n, 3))
    inertias = np.reshape(params['links.inertia'], (n, 6))
    base_M_sensor = _trans(*params.get('sensor.position', [0.0] * 3)) @ rpy_to_matrix_h(
        params.get('sensor.rpy', [0.0] * 3))
    parts = ['<robot name="from_dh">', '<link name="world"/>', '<link name="ft_sensor">'
             + inertial(9.0, [0.0, 0.0, 0.01], np.eye(3)) + '</link>',
             joint('mount', 'fixed', 'world', 'ft_sensor', world_M_sensor),
             '<link name="base_link">' + inertial(
                 max(params.get('base.mass', 0.0), 0.0) or 1e-12,
                 params.get('base.com', [0.0] * 3), 1e-6 * np.eye(3)) + '</link>',
             joint('sensor_to_base', 'fixed', 'ft_sensor', 'base_link',
                   np.linalg.inv(base_M_sensor))]
    parent = 'base_link'
    tail = np.eye(4)
    for i in range(n):
        kind = 'continuous' if i % 2 == 0 else 'revolute'
        name = params['joint_names'][i]
        link = f'link{i + 1}'
        body = inertial(masses[i], coms[i], tensor(inertias[i]),
                        rpy_to_matrix(rng.uniform(-math.pi, math.pi, 3)))
        if params['dh.convention'] == 'modified':
            pose = _rx(alpha[i]) @ _trans(a[i], 0, 0) @ _rz(offsets[i]) @ _trans(0, 0, d[i])
            parts.append(f'<link name="{link}">{body}</link>')
            parts.append(joint(name, kind, parent, link, pose))
        else:
            pose = tail @ _rz(offsets[i])
            tail = _trans(0, 0, d[i]) @ _trans(a[i], 0, 0) @ _rx(alpha[i])
            parts.append(f'<link name="{link}"/>')
            parts.append(joint(name, kind, parent, link, pose))
            parts.append(f'<link name="dh{i + 1}">{body}</link>')
            parts.append(joint(f'{link}_to_dh{i + 1}', 'fixed', link, f'dh{i + 1}', tail))
        parent = link
    parts += ['<link name="other_base">' + inertial(3.0, [0.1, 0, 0], np.eye(3)) + '</link>',
              joint('other_mount', 'fixed', 'world', 'other_base', _trans(1.0, 0, 0)),
              '<link name="other_link">' + inertial(2.0, [0.2, 0, 0], np.eye(3)) + '</link>',
              joint('other_joint', 'revolute', 'other_base', 'other_link', _trans(0, 0, 0.1)),
              '</robot>']
    world_M_base = world_M_sensor @ np.linalg.inv(base_M_sensor)
    gravity = world_M_base[:3, :3] @ np.asarray(params.get('gravity', [0.0, 0.0, -G]))
    return '\n'.join(parts), gravity


def rpy_to_matrix_h(rpy):
    """(4, 4) rotation of URDF roll, pitch, yaw."""
    m = np.eye(4)
    m[:3, :3] = rpy_to_matrix(rpy)
    return m


def example_robot_data(relative: str):
    """Return a file of the example-robot-data package (pip), e.g. its robots' URDFs."""
    from importlib.metadata import distribution

    return Path(distribution('example-robot-data').locate_file(
        'cmeel.prefix/share/example-robot-data/robots')) / relative


def with_sensor_link(xml: str, robot_root: str, sensor: str = 'ft_sensor',
                     height: float = 0.02) -> str:
    """
    Put a sensor link under a robot's root link, the root ``height`` (m) above its frame.

    What doc/urdf.md tells users to do: a link and a fixed joint from it to the robot's
    root; a joint that mounted the root (on ``world``) now mounts the sensor.
    """
    robot = ElementTree.fromstring(xml)
    for child in robot.iter('child'):
        if child.get('link') == robot_root:
            child.set('link', sensor)
    ElementTree.SubElement(robot, 'link', name=sensor)
    mount = ElementTree.SubElement(robot, 'joint', name=f'{sensor}_mount', type='fixed')
    ElementTree.SubElement(mount, 'parent', link=sensor)
    ElementTree.SubElement(mount, 'child', link=robot_root)
    ElementTree.SubElement(mount, 'origin', xyz=f'0 0 {height}', rpy='0 0 0')
    return ElementTree.tostring(robot, encoding='unicode')
