"""
The robot model from a URDF (xacro already expanded).

What loads the sensor is the subtree below the sensor link: the URDF is cut there, the
sensor link becoming the root (its own inertial dropped: it is the sensor's measuring side),
and Pinocchio builds the model from that subtree (``buildModelFromXML``), merging every link
fixed to a moving one into it, and the links fixed to the sensor link into the universe: the
base part. The universe frame is the sensor link's frame.

Joints: revolute, continuous (rebuilt as revolute joints: the dynamics do not care that it
has no limits, and q stays one angle) and prismatic; fixed ones are merged. A mimic joint
follows its leader (multiplier q + offset); a movable joint the detector does not follow is
held at zero (a mimic of it at its offset): it is locked there, its links merged into their
parent like a fixed joint's, their mass still loading the sensor.

Collision geometry gives the links' radii for the localizer: cylinders, spheres, capsules
and boxes (half the box's middle side); meshes are ignored (their links keep radius 0, the
point nearest the skeleton, unless ``skeleton.radius`` is given).
"""

import math
from typing import Dict, List, Mapping, Optional, Sequence, Tuple
import warnings
import xml.etree.ElementTree as ElementTree

import numpy as np
import pinocchio as pin

from .description import RigidBody
from .robot import expressed_in, RobotModel, with_link_inertias
from .validation import ParameterError, PhysicsWarning

MOVABLE = ('revolute', 'continuous', 'prismatic')
_AXES = {(1.0, 0.0, 0.0): pin.JointModelRX, (0.0, 1.0, 0.0): pin.JointModelRY,
         (0.0, 0.0, 1.0): pin.JointModelRZ}


class _Tree:
    """The URDF's links and joints: names, types, parents and children (document order)."""

    def __init__(self, xml: str, source: str):
        try:
            robot = ElementTree.fromstring(xml)
        except ElementTree.ParseError as error:
            raise ParameterError(source, f'is not valid XML: {error}') from None
        if robot.tag != 'robot':
            raise ParameterError(source, f'is not a URDF: its root element is <{robot.tag}>')
        self.robot = robot
        self.links = {link.get('name'): link for link in robot.findall('link')}
        self.joints = {joint.get('name'): joint for joint in robot.findall('joint')}
        self.parent_joint: Dict[str, ElementTree.Element] = {}
        self.child_joints: Dict[str, List[ElementTree.Element]] = {name: [] for name in self.links}
        for name, joint in self.joints.items():
            parent, child = joint.find('parent'), joint.find('child')
            parent = None if parent is None else parent.get('link')
            child = None if child is None else child.get('link')
            if parent not in self.links or child not in self.links:
                raise ParameterError(source, f'joint {name!r} links {parent!r} to {child!r}, '
                                             'not both links of the URDF')
            if child in self.parent_joint:
                raise ParameterError(source, f'link {child!r} is the child of two joints')
            self.parent_joint[child] = joint
            self.child_joints[parent].append(joint)

    @staticmethod
    def child(joint: ElementTree.Element) -> str:
        return joint.find('child').get('link')

    def below(self, link: str) -> Tuple[List[str], List[ElementTree.Element]]:
        """Links and joints below ``link`` (itself included), depth-first, document order."""
        links, joints = [], []

        def visit(name):
            links.append(name)
            for joint in self.child_joints[name]:
                joints.append(joint)
                visit(self.child(joint))

        visit(link)
        return links, joints


def _subtree_xml(tree: _Tree, links: Sequence[str], joints: Sequence[ElementTree.Element]
                 ) -> str:
    """Write the URDF of the subtree, sensor link as root without its inertial, no geometry."""
    robot = ElementTree.Element('robot', name=tree.robot.get('name', 'robot'))
    for i, name in enumerate(links):
        link = ElementTree.SubElement(robot, 'link', name=name)
        inertial = tree.links[name].find('inertial')
        if i > 0 and inertial is not None:
            link.append(inertial)
    for joint in joints:
        robot.append(joint)
    return ElementTree.tostring(robot, encoding='unicode')


def _axis(joint: ElementTree.Element) -> np.ndarray:
    element = joint.find('axis')
    axis = np.array([1.0, 0.0, 0.0]) if element is None else np.array(
        [float(v) for v in element.get('xyz', '1 0 0').split()])
    return axis / np.linalg.norm(axis)


def _bounded(model: pin.Model, tree: _Tree) -> pin.Model:
    """
    Rebuild ``model`` with every continuous joint as a revolute one (q one angle, nq = nv).

    Pinocchio models a continuous joint by (cos q, sin q); the dynamics are the same.
    """
    bounded = pin.Model()
    bounded.name = model.name
    bounded.inertias[0] = model.inertias[0]
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.shortname().startswith(('JointModelRUB', 'JointModelRevoluteUnbounded')):
            axis = _axis(tree.joints[model.names[j]])
            kind = _AXES.get(tuple(axis.tolist()))
            joint = kind() if kind is not None else pin.JointModelRevoluteUnaligned(axis)
        bounded.addJoint(model.parents[j], joint, model.jointPlacements[j], model.names[j])
        bounded.inertias[j] = model.inertias[j]
    return bounded


def _held_fixed(model: pin.Model, mimics: Mapping[str, Optional[Tuple[str, float, float]]],
                followed: Sequence[str]) -> pin.Model:
    """
    Lock the joints no followed joint drives: held at zero (a mimic of one at its offset).

    Their links then move rigidly with their parent, as Pinocchio merges a fixed joint: the
    same load at a smaller model.
    """
    locked, q = [], pin.neutral(model)
    for j in range(1, model.njoints):
        leader, _, offset = mimics[model.names[j]] or (model.names[j], 1.0, 0.0)
        if leader not in followed:
            locked.append(j)
            start = model.idx_qs[j]
            if model.nqs[j] == 2:  # continuous: (cos, sin)
                q[start:start + 2] = math.cos(offset), math.sin(offset)
            else:
                q[start] = offset
    if not locked:
        return model
    reduced = pin.buildReducedModel(model, locked, q)
    return reduced


def _mimic(tree: _Tree, name: str, source: str, movable: Sequence[str]
           ) -> Optional[Tuple[str, float, float]]:
    """(leader, multiplier, offset) of a mimic joint, resolved to a joint that is no mimic."""
    multiplier, offset, seen = 1.0, 0.0, {name}
    leader = None
    element = tree.joints[name].find('mimic')
    while element is not None:
        leader = element.get('joint')
        if leader not in movable:
            raise ParameterError(source, f'joint {name!r} mimics {leader!r}, not a movable '
                                         'joint below model.sensor_link')
        if leader in seen:
            raise ParameterError(source, f'joint {name!r}: its mimic joints form a loop')
        seen.add(leader)
        factor = float(element.get('multiplier', 1.0))
        multiplier, offset = factor * multiplier, factor * offset + float(
            element.get('offset', 0.0))
        element = tree.joints[leader].find('mimic')
    return None if leader is None else (leader, multiplier, offset)


def _origin(element: ElementTree.Element) -> pin.SE3:
    """Read the pose of a URDF ``<origin>`` (identity when absent)."""
    origin = element.find('origin')
    if origin is None:
        return pin.SE3.Identity()
    xyz = [float(v) for v in origin.get('xyz', '0 0 0').split()]
    rpy = [float(v) for v in origin.get('rpy', '0 0 0').split()]
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz))


def _primitive(collision: ElementTree.Element) -> Optional[Tuple[float, np.ndarray]]:
    """
    Radius (m) and axis points (k, 3) of a collision primitive in its link's frame.

    Cylinders and capsules: their radius and the two ends of their axis (z); spheres: their
    radius and centre; boxes: half their middle side and the two ends of their longest
    axis. None for a mesh.
    """
    geometry = collision.find('geometry')
    if geometry is None:
        return None
    pose = _origin(collision)
    for shape in ('cylinder', 'capsule'):
        element = geometry.find(shape)
        if element is not None:
            half = 0.5 * float(element.get('length'))
            return float(element.get('radius')), np.array(
                [pose.act(np.array([0.0, 0.0, z])) for z in (-half, half)])
    element = geometry.find('sphere')
    if element is not None:
        return float(element.get('radius')), pose.translation[None, :].copy()
    element = geometry.find('box')
    if element is not None:
        size = np.array([float(v) for v in element.get('size').split()])
        longest = np.zeros(3)
        longest[int(np.argmax(size))] = 0.5 * float(size.max())
        return 0.5 * float(np.sort(size)[1]), np.array(
            [pose.act(-longest), pose.act(longest)])
    return None


def _geometry(tree: _Tree, links: Sequence[str], frames: Mapping[str, Tuple[int, pin.SE3]]
              ) -> Tuple[float, List[np.ndarray]]:
    """
    Gather the collision primitives of the URDF links merged into one body (joint frame).

    Returns the largest radius (0 without primitives), m, and each primitive's axis (its
    two end points (2, 3); a sphere's centre twice), m.
    """
    radius, axes = 0.0, []
    for link in links:
        placement = frames[link][1]
        for collision in tree.links[link].findall('collision'):
            primitive = _primitive(collision)
            if primitive is not None:
                radius = max(radius, primitive[0])
                points = np.array([placement.act(p) for p in primitive[1]])
                axes.append(points if len(points) == 2 else np.vstack([points, points]))
    return radius, axes


def _chain(start: np.ndarray, axes: Sequence[np.ndarray], end: np.ndarray) -> np.ndarray:
    """
    Join primitives' axes into one polyline from ``start`` to ``end`` (m).

    From the current point, the nearest primitive not yet visited is entered at its nearer
    end and left at the other (a link's cylinders and spheres usually chain end to end).
    """
    points, current, left = [start], start, list(axes)
    while left:
        distances = [min(np.linalg.norm(axis - current, axis=1)) for axis in left]
        axis = left.pop(int(np.argmin(distances)))
        if np.linalg.norm(axis[1] - current) < np.linalg.norm(axis[0] - current):
            axis = axis[::-1]
        points += [axis[0], axis[1]]
        current = axis[1]
    points.append(end)
    polyline = np.array(points)
    keep = np.r_[True, np.linalg.norm(np.diff(polyline, axis=0), axis=1) > 1e-9]
    polyline = polyline[keep]
    return polyline if len(polyline) > 1 else np.vstack([polyline, polyline])


def _frames(model: pin.Model) -> Dict[str, Tuple[int, pin.SE3]]:
    """Each URDF link's Pinocchio joint and placement in that joint's frame."""
    return {frame.name: (frame.parentJoint, frame.placement) for frame in model.frames
            if frame.type == pin.FrameType.BODY}


def _skeletons(model: pin.Model, frames: Mapping[str, Tuple[int, pin.SE3]],
               link_joints: Sequence[int], base: RigidBody, tip: Optional[np.ndarray],
               geometry: Sequence[Sequence[np.ndarray]]) -> Tuple[np.ndarray, ...]:
    """
    Polylines through the base part and each followed link, in their frames, m.

    A link runs from its joint's origin through its centre of mass to the origin of the
    next followed joint it carries; a link carrying none (the last one) to ``tip`` when
    given, else to its farthest fixed frame (a flange, a tool frame), else to twice its
    centre of mass. A link with collision primitives runs instead from its joint's origin
    along those primitives' axes to that end (a joint origin often lies at one end of the
    link's body, not inside it: the primitives show where the body is).
    """
    def placement_in(ancestor: int, joint: int) -> Optional[pin.SE3]:
        placement = pin.SE3.Identity()
        while joint != ancestor:
            if joint == 0:
                return None
            placement = model.jointPlacements[joint] * placement
            joint = model.parents[joint]
        return placement

    def next_origin(joint: int) -> Optional[np.ndarray]:
        for other in link_joints:
            if other != joint:
                placement = placement_in(joint, other)
                if placement is not None:
                    return placement.translation.copy()
        return None

    skeletons = []
    for i, joint in enumerate((0,) + tuple(link_joints)):
        com = base.com if joint == 0 else np.array(model.inertias[joint].lever)
        end = next_origin(joint)
        if end is None and tip is not None and i == len(link_joints):
            end = np.asarray(tip, dtype=float)
        if end is None:
            fixed = [placement.translation for parent, placement in frames.values()
                     if parent == joint]
            farthest = max(fixed, key=np.linalg.norm, default=np.zeros(3))
            end = np.array(farthest) if np.linalg.norm(farthest) > 1e-9 else 2.0 * com
        if len(geometry[i]):
            skeletons.append(_chain(np.zeros(3), geometry[i], end))
        else:
            skeletons.append(np.array([np.zeros(3), com, end]))
    return tuple(skeletons)


def robot_model_from_urdf(xml: str, sensor_link: str, joint_names: Optional[Sequence[str]] = None,
                          links: Optional[Sequence[RigidBody]] = None,
                          gravity=(0.0, 0.0, -9.80665), payload: Optional[RigidBody] = None,
                          payload_frame: str = '', radii: Optional[np.ndarray] = None,
                          tip: Optional[np.ndarray] = None,
                          source: str = 'model.urdf_file') -> RobotModel:
    """
    Build the :class:`RobotModel` of the subtree of a URDF below its sensor link.

    Parameters
    ----------
    xml : str
        The URDF.
    sensor_link : str
        The link whose frame is the sensor's; fixed to the URDF's root.
    joint_names : sequence of str, optional
        The joints the detector follows; default: every movable joint below the sensor that
        is not a mimic joint, depth-first.
    links : sequence of RigidBody, optional
        Replace the followed links' inertial data (each in its joint's child link frame).
    gravity : array_like
        (3,) gravity in the URDF's root frame, m/s^2.
    payload : RigidBody, optional
        Carried by the last followed link, given in ``payload_frame``.
    payload_frame : str
        A link fixed to the last followed link; empty: that link.
    radii : numpy.ndarray, optional
        (n + 1,) replace the radii from the collision geometry, m.
    tip : numpy.ndarray, optional
        (3,) far end of the last link's skeleton in its frame, m.
    source : str
        The parameter the URDF came from, named in errors.

    Raises
    ------
    ParameterError
        Naming the parameter at fault: the URDF's source, ``model.sensor_link``,
        ``joint_names``, ``payload.frame``.

    """
    tree = _Tree(xml, source)
    if sensor_link not in tree.links:
        raise ParameterError('model.sensor_link', f'{sensor_link!r} is not a link of the URDF')
    link = sensor_link
    while link in tree.parent_joint:
        joint = tree.parent_joint[link]
        if joint.get('type') != 'fixed':
            raise ParameterError('model.sensor_link', f'{sensor_link!r} is moved by joint '
                                 f'{joint.get("name")!r} ({joint.get("type")}): the sensor must '
                                 "be fixed to the URDF's root")
        link = joint.find('parent').get('link')
    subtree_links, subtree_joints = tree.below(sensor_link)
    for joint in subtree_joints:
        if joint.get('type') not in MOVABLE + ('fixed',):
            raise ParameterError(source, f'joint {joint.get("name")!r} is '
                                         f'{joint.get("type")!r}: below the sensor only '
                                         'revolute, continuous, prismatic and fixed joints '
                                         'are supported')
    movable = [joint.get('name') for joint in subtree_joints if joint.get('type') in MOVABLE]
    mimics = {name: _mimic(tree, name, source, movable) for name in movable}
    independent = [name for name in movable if mimics[name] is None]
    if not independent:
        raise ParameterError('model.sensor_link', f'no movable joint below {sensor_link!r}')
    if joint_names is None or len(joint_names) == 0:
        joint_names = tuple(independent)
    joint_names = tuple(joint_names)
    for name in joint_names:
        if name not in independent:
            why = f'mimics {mimics[name][0]!r}' if name in movable else \
                f'is not a movable joint below {sensor_link!r}'
            raise ParameterError('joint_names', f'{name!r} {why} (movable joints there: '
                                                f'{", ".join(independent)})')
    if len(set(joint_names)) != len(joint_names):
        raise ParameterError('joint_names', f'has duplicates: {list(joint_names)}')

    try:
        full = pin.buildModelFromXML(xml)
        built = pin.buildModelFromXML(_subtree_xml(tree, subtree_links, subtree_joints))
    except Exception as error:  # Pinocchio's parser raises bare RuntimeErrors and others
        raise ParameterError(source, 'cannot be built by Pinocchio: '
                             + ' '.join(str(error).split())) from None
    root_M_sensor = full.frames[full.getFrameId(sensor_link)].placement
    reduced = _held_fixed(built, mimics, joint_names)
    model = _bounded(reduced, tree)
    model.gravity = pin.Motion(root_M_sensor.rotation.T @ np.asarray(gravity, dtype=float),
                               np.zeros(3))
    frames = _frames(reduced)
    n = len(joint_names)
    link_joints = tuple(model.getJointId(name) for name in joint_names)
    identity = tuple(pin.SE3.Identity() for _ in range(n))
    if links is not None:
        model = with_link_inertias(model, link_joints, identity, links)

    selection, offset = np.zeros((model.nv, n)), np.zeros(model.nq)
    column = {name: k for k, name in enumerate(joint_names)}
    for j in range(1, model.njoints):
        name, row = model.names[j], model.idx_vs[j]
        leader, multiplier, constant = mimics[name] or (name, 1.0, 0.0)
        offset[model.idx_qs[j]] = constant
        if leader in column:
            selection[row, column[leader]] = multiplier

    base = RigidBody(mass=float(model.inertias[0].mass), com=np.array(model.inertias[0].lever),
                     inertia=np.zeros((3, 3)))
    moving = sum(model.inertias[j].mass for j in range(1, model.njoints))
    if moving <= 0.0:
        raise ParameterError(source, f'has no inertials below {sensor_link!r} (every moving '
                                     'link has mass 0): give them in the URDF or as '
                                     'links.mass, links.com and links.inertia')
    for name, joint in zip(joint_names, link_joints):
        if model.inertias[joint].mass <= 0.0:
            warnings.warn(f'parameter {source!r}: the link moved by {name!r} has no mass',
                          PhysicsWarning, stacklevel=2)

    last = link_joints[-1]
    payload_frames = {name: placement for name, (parent, placement) in frames.items()
                      if parent == last}
    payload_frames[''] = pin.SE3.Identity()
    if payload_frame not in payload_frames:
        known = ', '.join(sorted(payload_frames)[1:])
        raise ParameterError('payload.frame', f'{payload_frame!r} is not a link fixed to the '
                                              f'last moving link (those are: {known})')
    carried = RigidBody(0.0, np.zeros(3), np.zeros((3, 3))) if payload is None else \
        expressed_in(payload, payload_frames[payload_frame])

    geometry = [_geometry(tree, [name for name, (parent, _) in frames.items() if parent == j],
                          frames) for j in (0,) + link_joints]
    if radii is None:
        radii = np.array([radius for radius, _ in geometry])
    return RobotModel(
        joint_names=joint_names, model=model, link_joints=link_joints, joint_M_links=identity,
        selection=selection, offset=offset, base=base,
        gravity=np.array(model.gravity.linear), base_M_sensor=np.eye(4),
        skeletons=_skeletons(model, frames, link_joints, base, tip,
                             [axes for _, axes in geometry]),
        radii=np.asarray(radii, dtype=float), payload=carried, payload_frames=payload_frames)
