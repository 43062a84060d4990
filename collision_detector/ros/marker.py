"""``~/contact_marker``: an RViz arrow ending at the contact point along the contact force."""

from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker

# s of sample time; the arrow is refreshed at most this often: RViz needs no more.
PERIOD = 0.02
# m/N; arrow length per newton of contact force (100 N: 0.2 m).
SCALE = 0.002
WELL_CONDITIONED_RGB = (0.1, 0.8, 0.1)
POORLY_CONDITIONED_RGB = (1.0, 0.6, 0.0)


class ContactMarker:
    """The arrow message, refreshed at most every :data:`PERIOD`, and its DELETE."""

    def __init__(self):
        self._msg = Marker(ns='contact', id=0, type=Marker.ARROW, action=Marker.ADD,
                           points=[Point(), Point()])
        self._msg.scale.x, self._msg.scale.y = 0.01, 0.02
        self._msg.color.a = 1.0
        self._stamp = -float('inf')

    def update(self, contact, stamp: float, sec: int, nanosec: int, frame: str):
        """Return the arrow for ``contact`` at a sample, or None when it is not yet due."""
        if stamp - self._stamp < PERIOD:
            return None
        self._stamp = stamp
        msg = self._msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        msg.header.frame_id = frame
        tail = contact.point - contact.force * SCALE
        msg.points[0].x, msg.points[0].y, msg.points[0].z = tail.tolist()
        msg.points[1].x, msg.points[1].y, msg.points[1].z = contact.point.tolist()
        msg.color.r, msg.color.g, msg.color.b = (
            WELL_CONDITIONED_RGB if contact.well_conditioned else POORLY_CONDITIONED_RGB)
        return msg

    def delete(self, sec: int, nanosec: int, frame: str) -> Marker:
        """Return the DELETE that removes the arrow when a collision ends."""
        self._stamp = -float('inf')
        msg = Marker(ns='contact', id=0, action=Marker.DELETE)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        msg.header.frame_id = frame
        return msg
