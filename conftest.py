"""Shared by every package's tests (pytest.ini's testpaths sit below this file)."""

import re
import sys
from pathlib import Path

import pytest

# What starts ROS/DDS in a test module: rclpy, a node run as a process, a ROS environment for a
# subprocess, the test's probe node (matatee_common.testing), a package executable (bringup).
_STARTS_DDS = re.compile(
    r"^\s*(import|from)\s+rclpy\b"
    r"|\b(NodeProcess|probe_graph|ros_env|python_node_cmd)\("
    r"|\bexecutable\(\s*'matatee_\w+'",
    re.M,
)


def _starts_dds(module) -> bool:
    """Whether the module's source, or that of a helper module beside it whose names it uses
    (control_support.py), starts ROS/DDS."""
    here = Path(module.__file__).parent
    sources = {Path(module.__file__)}
    for value in vars(module).values():
        owner = (
            value
            if isinstance(value, type(sys))
            else sys.modules.get(getattr(value, '__module__', None) or '')
        )
        path = getattr(owner, '__file__', None)
        if path and Path(path).parent == here:
            sources.add(Path(path))
    return any(_STARTS_DDS.search(p.read_text()) for p in sources)


@pytest.hookimpl(tryfirst=True)  # before -m deselects: `-m "not dds"` checks every module too
def pytest_collection_modifyitems(config, items):
    """A test module that starts ROS/DDS must carry the `dds` marker (pytestmark =
    pytest.mark.dds), so that `pytest -m "not dds"` (make test-quick) leaves it out."""
    verdict = {}
    unmarked = set()
    for item in items:
        module = getattr(item, 'module', None)
        if module is None or item.get_closest_marker('dds') is not None:
            continue
        if module not in verdict:
            verdict[module] = _starts_dds(module)
        if verdict[module]:
            unmarked.add(Path(module.__file__).relative_to(config.rootpath).as_posix())
    if unmarked:
        raise pytest.UsageError(
            'tests that start ROS/DDS without the dds marker (add '
            '`pytestmark = pytest.mark.dds`): ' + ', '.join(sorted(unmarked))
        )


@pytest.fixture(autouse=True, scope='module')
def _release_domain_ids():
    """Give back the ROS domain ids a test module claimed once its fixtures are torn down: a
    test run holds only the current module's ids, so two runs on one machine do not run out."""
    try:
        from matatee_common import processes
    except ImportError:  # the ROS-free core tests, run without the ROS packages
        yield
        return
    mark = processes.held_domain_count()
    yield
    processes.release_domain_ids(mark)
