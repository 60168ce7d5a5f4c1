#!/usr/bin/env python3
"""Rewrite the build machine's paths baked into the ROS wheels' exported CMake files.

The PyPI wheels of ROS 2 Jazzy were built in a manylinux container; their exported
targets name /opt/python/cpXY-cpXY/include/pythonX.Y and that interpreter's numpy
include dir, which do not exist here, so CMake's generate step fails
(docs/ros2-on-pypi.md#trap-3). This rewrites both strings to this interpreter's paths.
Idempotent: a second run finds nothing to change.
"""

import pathlib
import re
import sys
import sysconfig

import numpy


def main(prefix: str) -> int:
    include = sysconfig.get_paths()['include']
    numpy_include = numpy.get_include()
    # Longest pattern first: the numpy path contains the python prefix.
    patterns = [
        (
            re.compile(
                r'/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/_core/include'
            ),
            numpy_include,
        ),
        (re.compile(r'/opt/python/cp3\d+-cp3\d+/include/python3\.\d+'), include),
    ]
    changed = 0
    for path in pathlib.Path(prefix, 'share').rglob('*.cmake'):
        text = path.read_text(errors='surrogateescape')
        new = text
        for pattern, replacement in patterns:
            new = pattern.sub(replacement, new)
        if new != text:
            path.write_text(new, errors='surrogateescape')
            changed += 1
    print(f'fix_ros_wheel_cmake: {changed} file(s) rewritten under {prefix}/share')
    return 0


if __name__ == '__main__':
    if len(sys.argv) != 2:
        sys.exit('usage: fix_ros_wheel_cmake.py VENV_PREFIX')
    sys.exit(main(sys.argv[1]))
