"""Start nodes from their installed executables, as `ros2 run` would, each in its own process
group (so a stop reaches its children too), with output to a log file. Used by bringup and tests."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

_next_domain = [os.getpid() % 90]
# lock files kept open: a domain id stays ours until released or this process exits
_held_domains = []


def claim_domain_id() -> int:
    """A ROS domain id (10..99) that no other bringup or test run on this machine holds: each
    id is claimed with an exclusive lock on /tmp/matatee-domain-<id>.lock, kept until
    release_domain_ids or exit, so concurrent runs never hear each other's graphs."""
    import fcntl

    for _ in range(90):
        domain = 10 + _next_domain[0] % 90
        _next_domain[0] += 1
        f = open(f'/tmp/matatee-domain-{domain}.lock', 'w')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held_domains.append(f)
        return domain
    raise RuntimeError('no free ROS domain id in 10..99 (other runs hold them all)')


def held_domain_count() -> int:
    """How many domain ids this process holds (a mark for release_domain_ids)."""
    return len(_held_domains)


def release_domain_ids(keep: int = 0) -> None:
    """Give back every domain id claimed after the first `keep` (a test module's ids once its
    processes are stopped), so one long test run does not hold all 90 until it exits. This process
    does not claim a released id again soon (claims go round the range)."""
    while len(_held_domains) > keep:
        _held_domains.pop().close()  # closing the file drops its lock


def ros_env(domain_id: int, **extra) -> dict:
    """This environment with loopback-only DDS on the given domain id."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env.update({k: str(v) for k, v in extra.items()})
    return env


def executable(package: str, name: str) -> Path:
    """Where `ros2 run package name` finds it: <prefix>/lib/<package>/<name>."""
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        path = Path(prefix) / 'lib' / package / name
        if path.is_file():
            return path
    raise FileNotFoundError(
        f'{package}/{name} not installed (run colcon build; source install/setup.bash)'
    )


def subscriber_matched(node, publisher, node_name: str) -> bool:
    """True once `publisher` is matched with every subscription the graph of `node` shows on
    its topic, one of them node_name's: the graph can list a subscription before the writer
    has matched it. A publisher whose first message that node must get (the recorder) waits
    for this: a volatile subscription gets nothing sent before the match."""
    infos = node.get_subscriptions_info_by_topic(publisher.topic_name)
    return any(
        i.node_name == node_name for i in infos
    ) and publisher.get_subscription_count() >= len(infos)


def unsubscribed_topics(
    domain_id: int, subscriber: str, publishers, timeout: float, alive=None, exclude=()
) -> list:
    """Wait until the node `subscriber` (a recorder) has a subscription on every topic that the
    nodes named in `publishers` publish, fnmatch patterns of `exclude` aside, as the graph shows
    them to a new participant on that domain (loopback DDS). Returns what is still missing after
    `timeout` s, or as soon as alive() turns false ([] = all there): topic names, or
    '<node>: no topics yet' for a publisher the graph does not show with a topic of its own."""
    import rclpy

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'  # as every node of the run
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node(
        'matatee_graph_probe', context=context, enable_rosout=False, start_parameter_services=False
    )
    deadline = time.monotonic() + timeout
    try:
        while True:
            missing = _unsubscribed(node, subscriber, publishers, exclude)
            if not missing or time.monotonic() > deadline or (alive is not None and not alive()):
                return missing
            time.sleep(0.05)  # the graph fills from DDS discovery; nothing to spin
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def _unsubscribed(node, subscriber, publishers, exclude) -> list:
    """One look at the graph for unsubscribed_topics."""
    import fnmatch

    from rclpy.node import NodeNameNonExistentError

    missing = []
    for name in publishers:
        try:
            published = node.get_publisher_names_and_types_by_node(name, '/')
        except NodeNameNonExistentError:
            published = []
        own = [t for t, _ in published if not any(fnmatch.fnmatchcase(t, pat) for pat in exclude)]
        if not own:
            missing.append(f'{name}: no topics yet')
        missing += [
            t
            for t in own
            if not any(i.node_name == subscriber for i in node.get_subscriptions_info_by_topic(t))
        ]
    return sorted(set(missing))


class NodeProcess:
    """A node started from its installed executable, as `ros2 run` would; output to a log file."""

    def __init__(
        self, package, name, domain_id, args=(), params_file=None, params=None, log_dir=None
    ):
        cmd = [str(executable(package, name))]
        ros_args = []
        if params_file:
            ros_args += ['--params-file', str(params_file)]
        for k, v in (params or {}).items():
            ros_args += ['-p', f'{k}:={_param(v)}']
        cmd += list(args)
        if ros_args:
            cmd += ['--ros-args'] + ros_args
        log_dir = Path(log_dir or os.environ.get('MATATEE_TEST_LOGS', '/tmp'))
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f'{name}-{domain_id}-{os.getpid()}-{time.monotonic_ns()}.log'
        self._log = open(self.log_path, 'w')
        self.name = name
        self.proc = subprocess.Popen(
            cmd,
            env=ros_env(domain_id),
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig=signal.SIGINT):
        """Send a signal to the node's whole process group (no-op once it is gone)."""
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, timeout=10.0) -> int:
        """SIGINT (as Ctrl-C), then SIGKILL after `timeout`; leaves nothing of the group behind."""
        if self.proc.poll() is None:
            self.signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.proc.wait(5)
        self.signal(signal.SIGKILL)  # any child the node left in its group
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def _param(v) -> str:
    """A -p value as rcl reads it (YAML): strings quoted, since YAML 1.1 reads y / no / on
    as booleans."""
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, str):
        import json

        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(_param(x) for x in v) + ']'
    return str(v)
