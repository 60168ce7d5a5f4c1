"""field_cylinder.py against magpylib's Cylinder, Carlson's integrals (scipy)
and the elementary on-axis formula."""

import math

import magpylib as magpy
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial.transform import Rotation
from scipy.special import ellipe, ellipkm1, elliprf, elliprj

from matatee_core.magnetics import field_cylinder as fc
from matatee_core.magnetics.field_dipole import dipole_field
from matatee_core.magnetics.magnets import MU0

SEED = 11

# The N45 actuator: 90 mm diameter, 90 mm long.
R_A = 0.045
LEN_A = 0.090
BR_A = 1.35


@pytest.fixture
def rng():
    return np.random.default_rng(SEED)


def cel_carlson(kc, p, c, s):
    """cel = c R_F(0, kc^2, 1) + (s - p c)/3 R_J(0, kc^2, 1, p) (Carlson,
    Numer. Math. 33 (1979); R_J is a principal value for p < 0)."""
    return c * elliprf(0.0, kc * kc, 1.0) + (s - p * c) / 3.0 * elliprj(0.0, kc * kc, 1.0, p)


def rel_err(B, ref):
    return np.linalg.norm(B - ref, axis=-1) / np.linalg.norm(ref, axis=-1)


# ---------------------------------------------------------------- cel


def test_cel_complete_integrals():
    kc = np.array([1.0, 0.9, 0.5, 0.1, 1e-3, 1e-8, 2.0])
    np.testing.assert_allclose(fc.cel(kc, 1.0, 1.0, 1.0), ellipkm1(kc * kc), rtol=1e-14)
    np.testing.assert_allclose(fc.cel(kc, 1.0, 1.0, kc * kc), ellipe(1.0 - kc * kc), rtol=1e-14)


def test_cel_matches_carlson_both_branches(rng):
    n = 2000
    kc = 10.0 ** rng.uniform(-6, 0.5, n)
    c = rng.normal(size=n)
    s = rng.normal(size=n)
    p_pos = 10.0 ** rng.uniform(-8, 2, n)
    p_neg = -(10.0 ** rng.uniform(-3, 1, n))
    for p in (p_pos, p_neg):
        ref = cel_carlson(kc, p, c, s)
        scale = np.abs(c) * elliprf(0.0, kc * kc, 1.0) + np.abs(s - p * c) / 3 * np.abs(
            elliprj(0.0, kc * kc, 1.0, np.abs(p))
        )
        err = np.abs(fc.cel(kc, p, c, s) - ref) / scale
        assert err.max() < 1e-12


def test_cel_matches_quadrature():
    for kc, p, c, s in [(0.3, 0.5, 0.7, -0.2), (0.8, 2.0, 1.0, -1.0), (0.05, 0.01, 1.0, 0.1)]:
        ref = quad(
            lambda t: (
                (c * math.cos(t) ** 2 + s * math.sin(t) ** 2)
                / (
                    (math.cos(t) ** 2 + p * math.sin(t) ** 2)
                    * math.sqrt(math.cos(t) ** 2 + kc**2 * math.sin(t) ** 2)
                )
            ),
            0,
            math.pi / 2,
            epsabs=0,
            epsrel=1e-13,
            limit=200,
        )[0]
        assert fc.cel(kc, p, c, s) == pytest.approx(ref, rel=1e-11)


def test_cel_p_zero_and_shapes():
    # p = 0 takes the p <= 0 branch; compare with the p -> 0+ limit for s = 0.
    ref = cel_carlson(0.4, 1e-300, 1.0, 0.0)
    assert fc.cel(0.4, 0.0, 1.0, 0.0) == pytest.approx(ref, rel=1e-12)
    assert isinstance(fc.cel(0.5, 1.0, 1.0, 1.0), float)
    out = fc.cel(np.array([[0.5], [0.2]]), np.array([1.0, 2.0, 3.0]), 1.0, 1.0)
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out[1, 2], fc.cel(0.2, 3.0, 1.0, 1.0), rtol=1e-15)


def test_cel_kc_zero_is_nan():
    assert math.isnan(fc.cel(0.0, 1.0, 1.0, 1.0))
    out = fc.cel(np.array([0.0, 0.5]), 1.0, 1.0, 1.0)
    assert math.isnan(out[0]) and out[1] == pytest.approx(ellipkm1(0.25), rel=1e-14)


def test_cel_bad_input():
    with pytest.raises(ValueError, match='kc'):
        fc.cel(np.nan, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match='p'):
        fc.cel(0.5, np.inf, 1.0, 1.0)


def test_cel_complex_step(rng):
    # Complex inputs (Re kc > 0, Re p > 0) give the analytic continuation: the real part is
    # the real cel (to rounding), Im cel(x + i h) / h the derivative (calibration's complex step).
    n = 200
    kc = 10.0 ** rng.uniform(-4, 1, n)
    p = 10.0 ** rng.uniform(-6, 1, n)
    s = rng.normal(size=n)
    h = 1e-20
    out = fc.cel(kc + 1j * h, p + 0j, 1.0, s)
    np.testing.assert_allclose(out.real, fc.cel(kc, p, 1.0, s), rtol=2e-15)
    d = 1e-6 * kc
    fd = (fc.cel(kc + d, p, 1.0, s) - fc.cel(kc - d, p, 1.0, s)) / (2.0 * d)
    np.testing.assert_allclose(out.imag / h, fd, rtol=1e-6, atol=1e-9)


# ---------------------------------------------------------------- the field


def magpy_cylinder(radius, length, br, position=(0, 0, 0), orientation=None):
    return magpy.magnet.Cylinder(
        polarization=(0, 0, br),
        dimension=(2 * radius, length),
        position=position,
        orientation=orientation,
    )


def sample_points(rng, R, L):
    """Cylindrical (rho, z) samples: off-axis, on-axis, near every surface,
    far, all outside the magnet; and a set inside."""
    n = 300
    out = []
    # off-axis, around the magnet
    out.append(np.column_stack([rng.uniform(0, 6 * R, n), rng.uniform(-6 * L, 6 * L, n)]))
    # on-axis, outside
    z = rng.uniform(L * 1.001, 10 * L, 50) * rng.choice([-1, 1], 50)
    out.append(np.column_stack([np.zeros(50), z]))
    # just outside the side surface and the end faces, and near the edges
    for eps in (1e-3, 1e-6, 1e-9):
        out.append(np.column_stack([np.full(n // 3, R * (1 + eps)), rng.uniform(-L, L, n // 3)]))
        out.append(
            np.column_stack(
                [rng.uniform(0, R, n // 3), L * (1 + eps) * rng.choice([-1, 1], n // 3)]
            )
        )
        ang = rng.uniform(0, 0.5 * math.pi, n // 3)
        out.append(np.column_stack([R + eps * R * np.cos(ang), L + eps * L * np.sin(ang)]))
    # far: 1 m to 30 m
    rr = 10.0 ** rng.uniform(0, 1.5, 100)
    th = rng.uniform(0, math.pi, 100)
    out.append(np.column_stack([rr * np.sin(th), rr * np.cos(th)]))
    pts = np.vstack(out)
    inside = (pts[:, 0] < R) & (np.abs(pts[:, 1]) < L)
    outside = pts[~inside]
    ins = np.column_stack([rng.uniform(0, R * 0.999, n), rng.uniform(-0.999 * L, 0.999 * L, n)])
    return outside, ins


def to_xyz(rng, rz):
    phi = rng.uniform(-math.pi, math.pi, len(rz))
    return np.column_stack([rz[:, 0] * np.cos(phi), rz[:, 0] * np.sin(phi), rz[:, 1]])


@pytest.mark.parametrize(
    'R, length, br', [(R_A, LEN_A, BR_A), (0.005, 0.030, 1.2), (0.020, 0.004, -1.4)]
)
def test_matches_magpylib_outside_and_inside(rng, R, length, br):
    outside, inside = sample_points(rng, R, length / 2)
    mag = magpy_cylinder(R, length, br)
    for rz, tol in ((outside, 1e-7), (inside, 1e-7)):
        pts = to_xyz(rng, rz)
        B = fc.cylinder_field(pts, np.zeros(3), np.array([0, 0, 1.0]), R, length, br)
        assert np.isfinite(B).all()
        err = rel_err(B, mag.getB(pts))
        assert err.max() < tol, (err.max(), rz[np.argmax(err)])


def test_matches_magpylib_in_rotated_poses(rng):
    for rotation in Rotation.random(20, random_state=SEED):
        pos = rng.uniform(-0.2, 0.2, 3)
        mag = magpy_cylinder(R_A, LEN_A, BR_A, position=pos, orientation=rotation)
        outside, _ = sample_points(rng, R_A, LEN_A / 2)
        pts = rotation.apply(to_xyz(rng, outside)) + pos
        axis = rotation.apply([0.0, 0.0, 1.0])
        B = fc.cylinder_field(pts, pos, axis, R_A, LEN_A, BR_A)
        err = rel_err(B, mag.getB(pts))
        assert err.max() < 1e-7


def test_actuator_reference_point_and_paper_sign_erratum():
    # docs/paper-errata.md E1: rho = 0.1 m, z = 0.05 m.
    ref = magpy_cylinder(R_A, LEN_A, BR_A).getB([0.1, 0.0, 0.05])
    b_rho, b_z = fc.cylinder_field_local(0.1, 0.05, R_A, LEN_A / 2, BR_A / MU0)
    assert b_rho == pytest.approx(ref[0], rel=1e-9)
    assert b_z == pytest.approx(ref[2], rel=1e-9)
    assert -0.0215 < b_z < -0.0200  # about -0.0204 T for Br = 1.32 T
    # The paper's eta = (rho - R)/(rho + R) gives a field of the wrong sign.
    rho, z, R, L = 0.1, 0.05, R_A, LEN_A / 2
    eta = (rho - R) / (rho + R)
    terms = []
    for xi in (z + L, z - L):
        a = 1 / math.sqrt(xi**2 + (rho + R) ** 2)
        k = math.sqrt((xi**2 + (rho - R) ** 2) * a * a)
        terms.append(xi * a * fc.cel(k, eta**2, 1.0, eta))
    b_z_paper = BR_A * R / (math.pi * (rho + R)) * (terms[0] - terms[1])
    assert b_z_paper > 0.15


def test_on_axis_closed_form(rng):
    R, L, br = R_A, LEN_A / 2, BR_A
    z = np.concatenate([rng.uniform(-5 * L, 5 * L, 200), [0.0, L, -L]])
    b_rho, b_z = fc.cylinder_field_local(np.zeros_like(z), z, R, L, br / MU0)
    ref = 0.5 * br * ((z + L) / np.hypot(z + L, R) - (z - L) / np.hypot(z - L, R))
    np.testing.assert_array_equal(b_rho, 0.0)
    np.testing.assert_allclose(b_z, ref, rtol=1e-13)


def test_surface_values_are_finite_and_side_value_is_mean():
    R, L, M = R_A, LEN_A / 2, BR_A / MU0
    z = np.linspace(-L, L, 41)[1:-1]
    b_rho, b_z = fc.cylinder_field_local(np.full_like(z, R), z, R, L, M)
    assert np.isfinite(b_rho).all() and np.isfinite(b_z).all()
    _, b_in = fc.cylinder_field_local(np.full_like(z, R * (1 - 1e-10)), z, R, L, M)
    _, b_out = fc.cylinder_field_local(np.full_like(z, R * (1 + 1e-10)), z, R, L, M)
    # b_z jumps by mu0 M = Br across the side (surface current), mean on it.
    np.testing.assert_allclose(b_in - b_out, BR_A, rtol=1e-6)
    np.testing.assert_allclose(b_z, 0.5 * (b_in + b_out), rtol=1e-6, atol=1e-6)
    # End faces: b_z continuous (no surface current there).
    rho = np.linspace(0, R, 21)[:-1]
    b_r0, b_z0 = fc.cylinder_field_local(rho, np.full_like(rho, L), R, L, M)
    _, b_z1 = fc.cylinder_field_local(rho, np.full_like(rho, L * (1 + 1e-10)), R, L, M)
    assert np.isfinite(b_r0).all()
    np.testing.assert_allclose(b_z0, b_z1, rtol=1e-6)


def test_edges_give_zero_not_nan():
    b_rho, b_z = fc.cylinder_field_local(
        np.array([R_A, R_A, 0.02]),
        np.array([LEN_A / 2, -LEN_A / 2, 0.0]),
        R_A,
        LEN_A / 2,
        BR_A / MU0,
    )
    np.testing.assert_array_equal(b_rho[:2], 0.0)
    np.testing.assert_array_equal(b_z[:2], 0.0)
    assert b_z[2] > 0.5
    B = fc.cylinder_field(
        [[R_A, 0, LEN_A / 2], [0, 0, 0]], np.zeros(3), [0, 0, 1], R_A, LEN_A, BR_A
    )
    assert np.isfinite(B).all()


def test_far_field_converges_to_dipole(rng):
    m = BR_A * math.pi * R_A**2 * LEN_A / MU0
    axis = Rotation.random(random_state=3).apply([0, 0, 1.0])
    dirs = rng.normal(size=(20, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    errs = []
    for dist in (0.5, 1.0, 2.0):
        pts = dist * dirs
        errs.append(
            rel_err(
                fc.cylinder_field(pts, np.zeros(3), axis, R_A, LEN_A, BR_A),
                dipole_field(pts, np.zeros(3), m * axis),
            ).max()
        )
    assert errs[0] < 0.01
    assert errs[2] < errs[1] / 3 < errs[0] / 9


def test_local_broadcast_and_scalar():
    b_rho, b_z = fc.cylinder_field_local(
        np.array([0.1, 0.2]), np.array([[0.0], [0.1]]), R_A, LEN_A / 2, 1e6
    )
    assert b_rho.shape == (2, 2)
    s = fc.cylinder_field_local(0.1, 0.0, R_A, LEN_A / 2, 1e6)
    assert isinstance(s[0], float) and isinstance(s[1], float)
    assert s[0] == pytest.approx(0.0, abs=1e-18)  # mid-plane: no radial field


def test_axis_normalized_and_moment_direction():
    pts = np.array([[0.0, 0.0, 0.2], [0.1, 0.05, -0.1]])
    a = fc.cylinder_field(pts, np.zeros(3), [0, 0, 5.0], R_A, LEN_A, BR_A)
    b = fc.cylinder_field(pts, np.zeros(3), [0, 0, 1.0], R_A, LEN_A, BR_A)
    np.testing.assert_allclose(a, b, rtol=1e-15)
    flipped = fc.cylinder_field(pts, np.zeros(3), [0, 0, -1.0], R_A, LEN_A, BR_A)
    np.testing.assert_allclose(flipped, -b, rtol=1e-14)
    assert b[0, 2] > 0  # above the north face the field points along the axis


@pytest.mark.parametrize(
    'call, match',
    [
        (lambda: fc.cylinder_field_local(-0.1, 0.0, R_A, 0.045, 1e6), 'rho'),
        (lambda: fc.cylinder_field_local(0.1, np.nan, R_A, 0.045, 1e6), 'finite'),
        (lambda: fc.cylinder_field_local(0.1, 0.0, 0.0, 0.045, 1e6), 'radius'),
        (lambda: fc.cylinder_field_local(0.1, 0.0, R_A, -1.0, 1e6), 'half_length'),
        (lambda: fc.cylinder_field_local(0.1, 0.0, R_A, 0.045, np.inf), 'magnetization'),
        (
            lambda: fc.cylinder_field(np.zeros((3, 2)), np.zeros(3), [0, 0, 1], R_A, LEN_A, BR_A),
            'sensors',
        ),
        (
            lambda: fc.cylinder_field(np.ones((3, 3)), np.zeros(3), [0, 0, 0], R_A, LEN_A, BR_A),
            'axis',
        ),
        (
            lambda: fc.cylinder_field(np.ones((3, 3)), [0, 0], [0, 0, 1], R_A, LEN_A, BR_A),
            'position',
        ),
        (
            lambda: fc.cylinder_field(np.ones((3, 3)), np.zeros(3), [0, 0, 1], R_A, 0.0, BR_A),
            'length',
        ),
        (
            lambda: fc.cylinder_field(np.ones((3, 3)), np.zeros(3), [0, 0, 1], R_A, LEN_A, 'x'),
            'remanence',
        ),
    ],
)
def test_bad_inputs_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_empty_inputs():
    B = fc.cylinder_field(np.empty((0, 3)), np.zeros(3), [0, 0, 1], R_A, LEN_A, BR_A)
    assert B.shape == (0, 3)
    assert fc.cel(np.array([]), 1.0, 1.0, 1.0).shape == (0,)
