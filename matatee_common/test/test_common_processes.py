"""Parameter values on the command line as rcl reads them (YAML);
domain ids claimed and released."""

import subprocess
import sys

from matatee_common import processes
from matatee_common.processes import _param


def test_strings_are_quoted_so_yaml_keeps_them_strings():
    assert _param('y') == '"y"'  # unquoted, YAML 1.1 reads y as true
    assert _param('/a b/c.yaml') == '"/a b/c.yaml"'


def test_numbers_bools_lists():
    assert _param(True) == 'true' and _param(False) == 'false'
    assert _param(0.25) == '0.25' and _param(3) == '3'
    assert _param([0.0, -1.0, 'x']) == '[0.0,-1.0,"x"]'


def _held_elsewhere(domain: int) -> bool:
    """Whether another process finds the domain id's lock taken."""
    probe = (
        'import fcntl, sys\n'
        f'f = open("/tmp/matatee-domain-{domain}.lock", "w")\n'
        'try:\n    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)\n'
        'except OSError:\n    sys.exit(1)\n'
    )
    return subprocess.run([sys.executable, '-c', probe]).returncode == 1


def test_claimed_domain_ids_are_held_until_released_back_to_the_mark():
    kept = processes.claim_domain_id()
    mark = processes.held_domain_count()
    later = [processes.claim_domain_id(), processes.claim_domain_id()]
    assert len({kept, *later}) == 3
    assert all(_held_elsewhere(d) for d in (kept, *later))
    processes.release_domain_ids(mark)
    assert processes.held_domain_count() == mark
    assert _held_elsewhere(kept)
    assert not any(_held_elsewhere(d) for d in later)
    processes.release_domain_ids(mark - 1)
    assert not _held_elsewhere(kept)
