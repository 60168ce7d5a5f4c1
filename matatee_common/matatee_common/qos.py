"""QoS profiles shared by every node, so publishers and subscribers always match."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Sensor streams at 100 Hz: reliable so the recorder and the estimator miss nothing on loopback;
# a short queue so a slow consumer sees fresh data rather than a backlog.
SENSOR = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=20,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def sensor(depth: int) -> QoSProfile:
    """SENSOR with another queue depth (a node's queue_size parameter, as robot_localization's)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=SENSOR.reliability,
        durability=SENSOR.durability,
    )


# Estimates and commands: same, depth for bursts.
STATE = SENSOR
# Rig description published once and kept for late joiners (and for the bag).
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
