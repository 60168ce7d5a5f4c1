"""Parameter values on the command line as rcl reads them (YAML)."""
from matatee_common.processes import _param


def test_strings_are_quoted_so_yaml_keeps_them_strings():
    assert _param('y') == '"y"'          # unquoted, YAML 1.1 reads y as true
    assert _param('/a b/c.yaml') == '"/a b/c.yaml"'


def test_numbers_bools_lists():
    assert _param(True) == 'true' and _param(False) == 'false'
    assert _param(0.25) == '0.25' and _param(3) == '3'
    assert _param([0.0, -1.0, 'x']) == '[0.0,-1.0,"x"]'
