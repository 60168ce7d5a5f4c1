"""Who else publishes on a topic a node obeys or owns. A second publisher on /actuator/command
(a bag replayed onto the live graph, a second controller) or on /actuator/pose (a second
driver or sim) makes the arm follow, or the controller believe, two sources at once: it is
reported on /diagnostics (ERROR, naming the other nodes) and logged once per change.

The check asks the ROS graph (Node.get_publishers_info_by_topic) on a timer; this node's own
publishers on a topic are not counted, a second process with the same node name is.
"""

from __future__ import annotations

from . import diagnostics

# s between graph checks: discovery itself takes about as long on loopback.
CHECK_PERIOD = 0.5


class PublisherWatch:
    """Publishers other than `node`'s own on each topic of `allowed` ({topic: how many other
    publishers are expected at most}, e.g. one controller on /actuator/command, nobody else on
    /actuator/pose). `on_change()` is called when the set of other publishers changes (e.g. to
    report /diagnostics at once)."""

    def __init__(self, node, allowed: dict, on_change=None, period=CHECK_PERIOD):
        self._node = node
        self._allowed = dict(allowed)
        self._on_change = on_change
        self.others = {
            topic: () for topic in self._allowed
        }  # topic -> other publishers' node names
        self._timer = node.create_timer(period, self.check)

    def _other_publishers(self, topic):
        """Sorted fully qualified node names of the topic's publishers, less this node's own."""
        node = self._node
        me = (node.get_name(), node.get_namespace())
        own = sum(1 for pub in node.publishers if pub.topic_name == topic)
        names = []
        for info in node.get_publishers_info_by_topic(topic):
            if (info.node_name, info.node_namespace) == me and own > 0:
                own -= 1
                continue
            names.append(f"{info.node_namespace.rstrip('/')}/{info.node_name}")
        return tuple(sorted(names))

    def excess(self):
        """{topic: other publishers} for every topic with more of them than allowed."""
        return {
            topic: names
            for topic, names in self.others.items()
            if len(names) > self._allowed[topic]
        }

    def check(self):
        """Query the graph; log each topic whose set of other publishers changed."""
        changed = False
        for topic, allowed in self._allowed.items():
            names = self._other_publishers(topic)
            if names == self.others[topic]:
                continue
            self.others[topic] = names
            changed = True
            if len(names) > allowed:
                self._node.get_logger().error(self._describe(topic, names))
            else:
                self._node.get_logger().info(
                    f'{topic}: publishers now {", ".join(names) or "none"} '
                    f'(at most {allowed} expected)'
                )
        if changed and self._on_change is not None:
            self._on_change()

    def _describe(self, topic, names):
        return (
            f'{len(names)} other publisher(s) on {topic}, at most {self._allowed[topic]} expected: '
            f'{", ".join(names)}'
        )

    def status(self, hardware_id=''):
        """'<node>: publishers' for /diagnostics: ERROR naming every excess, else OK; the other
        publishers of each topic as values. (Logged by check(), once per change.)"""
        excess = self.excess()
        values = {topic: ', '.join(names) or 'none' for topic, names in self.others.items()}
        level, message = diagnostics.OK, 'one source per topic'
        if excess:
            level, message = (
                diagnostics.ERROR,
                '; '.join(self._describe(t, n) for t, n in excess.items()),
            )
        return diagnostics.make_status(
            f'{self._node.get_name()}: publishers', level, message, values, hardware_id=hardware_id
        )


def wait_delivered(logger, publishers: dict, timeout: float = 2.0) -> bool:
    """Before a node exits: wait until every reliable subscriber has acknowledged what each of
    `publishers` ({topic: Publisher}) sent, at most `timeout` s in all. A writer destroyed at
    once loses its last messages to a subscriber still catching up (replay_node's last sample,
    keyboard_teleop's releasing neutral Joy). False, with a warning, if one was not."""
    import time

    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout
    for topic, pub in publishers.items():
        left = deadline - time.monotonic()
        if left <= 0 or not pub.wait_for_all_acked(Duration(seconds=left)):
            logger.warning(f'exiting before every subscriber acknowledged {topic}')
            return False
    return True
