"""magnets.py: volumes, moments (checked against magpylib's far fields) and
input validation."""

import math

import magpylib as magpy
import numpy as np
import pytest

from matatee_core.magnetics import magnets


def test_mu0_is_codata():
    assert magnets.MU0 == pytest.approx(4e-7 * math.pi, rel=1e-9)


def test_volumes():
    assert magnets.cuboid_volume((0.020, 0.015, 0.011)) == pytest.approx(3.3e-6, rel=1e-14)
    assert magnets.cuboid_volume(np.array([1.0, 2.0, 3.0])) == 6.0
    assert magnets.cylinder_volume(0.09, 0.09) == pytest.approx(
        math.pi * 0.045**2 * 0.09, rel=1e-15
    )


def test_paper_moments():
    # docs/paper-errata.md E8: about 3.8 and 600 A m^2.
    m_c = magnets.moment_from_remanence(1.45, magnets.cuboid_volume((0.020, 0.015, 0.011)))
    m_a = magnets.moment_from_remanence(1.32, magnets.cylinder_volume(0.09, 0.09))
    assert 3.7 < m_c < 3.9
    assert 590 < m_a < 610


@pytest.mark.parametrize(
    'source, volume',
    [
        (
            magpy.magnet.Cuboid(polarization=(0, 0, 1.45), dimension=(0.020, 0.015, 0.011)),
            magnets.cuboid_volume((0.020, 0.015, 0.011)),
        ),
        (
            magpy.magnet.Cylinder(polarization=(0, 0, 1.32), dimension=(0.09, 0.09)),
            magnets.cylinder_volume(0.09, 0.09),
        ),
    ],
)
def test_moment_reproduces_far_field(source, volume):
    br = source.polarization[2]
    m = magnets.moment_from_remanence(br, volume)
    dip = magpy.misc.Dipole(moment=(0, 0, m))
    pts = np.array([[0, 0, 5.0], [5.0, 0, 0], [3.0, -2.0, 4.0]])
    ref = dip.getB(pts)
    np.testing.assert_allclose(source.getB(pts), ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())


@pytest.mark.parametrize(
    'call, match',
    [
        (lambda: magnets.moment_from_remanence(0.0, 1e-6), 'remanence'),
        (lambda: magnets.moment_from_remanence(-1.3, 1e-6), 'remanence'),
        (lambda: magnets.moment_from_remanence(float('nan'), 1e-6), 'remanence'),
        (lambda: magnets.moment_from_remanence('N52', 1e-6), 'remanence'),
        (lambda: magnets.moment_from_remanence(1.4, float('inf')), 'volume'),
        (lambda: magnets.moment_from_remanence(1.4, None), 'volume'),
        (lambda: magnets.cuboid_volume((0.02, 0.015)), 'dims'),
        (lambda: magnets.cuboid_volume('abc'), 'dims'),
        (lambda: magnets.cuboid_volume((0.02, 'x', 0.011)), 'dims'),
        (lambda: magnets.cuboid_volume((0.02, -0.015, 0.011)), r'dims\[1\]'),
        (lambda: magnets.cuboid_volume((0.02, 0.015, float('nan'))), r'dims\[2\]'),
        (lambda: magnets.cylinder_volume(0.0, 0.09), 'diameter'),
        (lambda: magnets.cylinder_volume(0.09, -0.09), 'length'),
    ],
)
def test_bad_inputs_raise_naming_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()
