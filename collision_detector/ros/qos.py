"""
The node's QoS profiles, among them the one that makes a silent ``~/collision`` detectable.

``~/collision`` carries one flag per wrench sample; a consumer cannot tell from the flags
alone a stalled or dead node from "no collision". Its publisher therefore offers:

* a *deadline* of :data:`COLLISION_DEADLINE`: ten sample periods of a 1 kHz sensor. A
  subscriber that requests a deadline (equal or longer: DDS matches a request with an offer
  at least as strict) is told by its middleware when no flag came within it;
* *automatic liveliness* with a lease of :data:`COLLISION_LEASE`: the node's participant
  asserts it while the process lives, so a subscriber learns within the lease that the
  node died, even between two flags.

Both are fixed when the publisher is created, before the sensor's rate is known: the
offered deadline is the tight end (a 1 kHz sensor), so that every consumer's request of
ten periods of its own, slower, sensor is compatible. A node with a slower sensor may offer
a longer one with rclpy's QoS overrides (``qos_overrides./<node>/collision.publisher.
deadline`` and ``...liveliness_lease_duration``, integers in ns, given at start).
``doc/integration.md`` shows a subscriber that treats a missed deadline as a collision.
"""

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import LivelinessPolicy
from rclpy.qos import QoSPolicyKind
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions

COLLISION_DEADLINE = Duration(nanoseconds=10_000_000)  # 10 ms
COLLISION_LEASE = Duration(nanoseconds=100_000_000)  # 100 ms

# Inputs: sensor-data QoS, deep enough to ride out a stall of 1 s at 1 kHz (0.2 s at 5 kHz):
# the queued samples are then judged late (and said so), not lost.
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# As deep as the input: the flags of a backlog's burst must not overrun the writer's history
# before a reliable reader acknowledged them.
COLLISION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE,
                           deadline=COLLISION_DEADLINE,
                           liveliness=LivelinessPolicy.AUTOMATIC,
                           liveliness_lease_duration=COLLISION_LEASE)
# What an integrator may override at start for ``~/collision`` (rclpy's own parameters).
COLLISION_OVERRIDES = QoSOverridingOptions(
    policy_kinds=(QoSPolicyKind.DEADLINE, QoSPolicyKind.LIVELINESS_LEASE_DURATION,
                  QoSPolicyKind.DEPTH))
