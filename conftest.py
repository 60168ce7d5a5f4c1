"""Shared by every package's tests (pytest.ini's testpaths sit below this file)."""
import pytest


@pytest.fixture(autouse=True, scope='module')
def _release_domain_ids():
    """Give back the ROS domain ids a test module claimed once its fixtures are torn down: a
    test run holds only the current module's ids, so two runs on one machine do not run out."""
    try:
        from matatee_common import processes
    except ImportError:          # the ROS-free core tests, run without the ROS packages
        yield
        return
    mark = processes.held_domain_count()
    yield
    processes.release_domain_ids(mark)
