"""Target paths: speed, arc length, the centreline target axis (normal to the
tangent, in the vertical plane, pointing down), in-place rotations."""

import math

import numpy as np
import pytest

from matatee_core.control.trajectory import (
    CentrelinePath,
    LinePath,
    RotationPath,
    load_centreline_csv,
    vertical_plane_axis,
)


def helix_points(n, radius=0.1, pitch=0.02, turns=0.5, z0=0.1):
    th = np.linspace(0.0, 2 * math.pi * turns, n)
    return np.column_stack(
        [radius * np.cos(th), radius * np.sin(th), z0 + pitch * th / (2 * math.pi)]
    )


def test_line_path_speed_and_end():
    path = LinePath([0, 0, 0.1], [0.3, 0.4, 0.1], speed=0.01, m_d=[0, 0, -2.0], t0=1.0)
    assert path.length == pytest.approx(0.5) and path.duration == pytest.approx(50.0)
    p, m, prog, done = path.target(0.5)
    np.testing.assert_allclose(p, [0, 0, 0.1])
    assert not done
    assert prog == 0.0
    p, m, prog, done = path.target(11.0)
    np.testing.assert_allclose(p, [0.06, 0.08, 0.1], atol=1e-15)  # 10 s at 10 mm/s
    np.testing.assert_allclose(m, [0, 0, -1.0])
    assert prog == pytest.approx(0.2) and not done
    p, _, prog, done = path.target(100.0)
    np.testing.assert_allclose(p, [0.3, 0.4, 0.1])
    assert prog == 1.0 and done
    with pytest.raises(ValueError, match='speed'):
        LinePath([0, 0, 0], [1, 0, 0], speed=0.0, m_d=[0, 0, 1])
    with pytest.raises(ValueError, match='coincide'):
        LinePath([0, 0, 0], [0, 0, 0], speed=1.0, m_d=[0, 0, 1])
    with pytest.raises(ValueError, match='m_d'):
        LinePath([0, 0, 0], [1, 0, 0], speed=1.0, m_d=[0, 0, 0])


def test_centreline_arc_length_matches_helix():
    pts = helix_points(25)
    path = CentrelinePath(pts, speed=0.01)
    exact = math.pi * math.sqrt(0.1**2 + (0.02 / (2 * math.pi)) ** 2)  # half a turn
    assert path.length == pytest.approx(exact, rel=1e-4)
    assert path.duration == pytest.approx(exact / 0.01)


def test_centreline_constant_speed_along_the_curve():
    path = CentrelinePath(helix_points(25), speed=0.01)
    dt = 0.05
    ts = np.arange(0.0, path.duration, dt)
    P = np.array([path.target(t).p_d for t in ts])
    v = np.linalg.norm(np.diff(P, axis=0), axis=1) / dt
    # chord speed of a 0.5 mm step on a 100 mm radius equals the arc speed to 1e-6
    np.testing.assert_allclose(v, 0.01, rtol=1e-3)
    prog = [path.target(t).progress for t in ts]
    assert np.all(np.diff(prog) > 0) and prog[0] == 0.0
    end = path.target(path.duration + 1)
    assert end.done and end.progress == 1.0
    np.testing.assert_allclose(end.p_d, helix_points(25)[-1], atol=1e-9)
    np.testing.assert_allclose(path.target(-5).p_d, helix_points(25)[0], atol=1e-12)


def test_centreline_target_axis_normal_vertical_plane_down():
    rng = np.random.default_rng(2)
    base = np.column_stack(
        [
            np.linspace(0, 0.2, 12),
            0.02 * np.sin(np.linspace(0, 3, 12)),
            0.1 + 0.03 * np.sin(np.linspace(0, 2, 12)),
        ]
    )
    pts = base + rng.normal(0, 2e-4, base.shape)
    path = CentrelinePath(pts, speed=0.01, smoothing=12 * (2e-4) ** 2)
    for t in np.linspace(0, path.duration, 17):
        tgt = path.target(t)
        tan = path.heading(t)
        # tangent by finite differences of the path itself
        h = 1e-3
        fd = (path.target(t + h).p_d - path.target(t - h).p_d) if 0 < t < path.duration else None
        if fd is not None:
            np.testing.assert_allclose(tan, fd / np.linalg.norm(fd), atol=1e-5)
        m = tgt.m_d
        assert np.linalg.norm(m) == pytest.approx(1.0)
        assert abs(m @ tan) < 1e-12  # normal to the tangent
        assert abs(m @ np.cross(tan, [0, 0, 1.0])) < 1e-12  # in the vertical plane
        assert m[2] < 0  # on the -z side
        # and it is the most downward such axis: the -z direction projected
        assert m[2] == pytest.approx(-math.sqrt(1 - tan[2] ** 2), abs=1e-12)


def test_centreline_refuses_vertical_tangent_and_bad_points():
    vertical = np.column_stack([np.zeros(6), np.linspace(0, 0.001, 6), np.linspace(0, 0.1, 6)])
    with pytest.raises(ValueError, match='vertical'):
        CentrelinePath(vertical, speed=0.01)
    with pytest.raises(ValueError, match='points'):
        CentrelinePath(np.zeros((5, 2)), speed=0.01)
    with pytest.raises(ValueError, match='points'):
        CentrelinePath([[0, 0, 0], [0, 0, 0]], speed=0.01)
    with pytest.raises(ValueError, match='vertical'):
        vertical_plane_axis([0, 0, 1])


def test_centreline_from_csv_mm_with_header(tmp_path):
    pts = helix_points(15) * 1000.0
    f = tmp_path / 'centreline.csv'
    f.write_text('x_mm,y_mm,z_mm\n' + '\n'.join(f'{a},{b},{c}' for a, b, c in pts) + '\n')
    np.testing.assert_allclose(load_centreline_csv(f, scale=1e-3), pts * 1e-3)
    path = CentrelinePath.from_csv(f, speed=0.01, scale=1e-3)
    np.testing.assert_allclose(path.target(0).p_d, pts[0] * 1e-3, atol=1e-12)
    empty = tmp_path / 'empty.csv'
    empty.write_text('a,b,c\n')
    with pytest.raises(ValueError, match='no x, y, z rows'):
        load_centreline_csv(empty)


def test_rotation_turn_about_x_15deg():
    """+15 deg about the probe x (the paper's turn): m_d stays normal to x,
    turns right-handedly about it, at the given rate; position held."""
    x = np.array([1.0, 0.0, 0.0])
    path = RotationPath(
        [0.01, 0.02, 0.1], [0, 0, -1.0], x, 'x', math.radians(15), rate=math.radians(10)
    )
    assert path.duration == pytest.approx(1.5)
    mid = path.target(0.75)
    ang = math.atan2(np.linalg.norm(np.cross([0, 0, -1.0], mid.m_d)), mid.m_d @ [0, 0, -1.0])
    assert math.degrees(ang) == pytest.approx(7.5)
    assert mid.progress == pytest.approx(0.5) and not mid.done
    end = path.target(10.0)
    th = math.radians(15)
    # R_x(th) (0, 0, -1) = (0, sin th, -cos th)
    np.testing.assert_allclose(end.m_d, [0, math.sin(th), -math.cos(th)], atol=1e-12)
    np.testing.assert_allclose(end.p_d, [0.01, 0.02, 0.1])
    assert end.done
    np.testing.assert_allclose(path.heading(10.0), x, atol=1e-12)


def test_rotation_anteflex_about_y_minus_15deg():
    x = np.array([0.0, 1.0, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, x)  # probe y = z x x = (1, 0, 0)
    path = RotationPath([0, 0, 0.1], z, x + 0.3 * z, 'y', -math.radians(15), rate=1.0)
    end = path.target(5.0)
    th = -math.radians(15)

    def rot(u):
        return u * math.cos(th) + np.cross(y, u) * math.sin(th)  # u normal to y

    np.testing.assert_allclose(end.m_d, rot(z), atol=1e-12)
    np.testing.assert_allclose(path.heading(5.0), rot(x), atol=1e-12)
    assert abs(end.m_d @ y) < 1e-12
    with pytest.raises(ValueError, match='axis'):
        RotationPath([0, 0, 0], z, x, 'z', 0.1, 1.0)
    with pytest.raises(ValueError, match='parallel'):
        RotationPath([0, 0, 0], z, z, 'x', 0.1, 1.0)
    with pytest.raises(ValueError, match='rate'):
        RotationPath([0, 0, 0], z, x, 'x', 0.1, -1.0)


def test_crop_centreline_keeps_the_arc_between_its_limits():
    """On a circle arc of radius 0.2 m the cropped points lie on the arc, every `step` m,
    from arc length s_start to s_end; s_end past the end stops at the end."""
    from matatee_core.control.trajectory import crop_centreline

    th = np.linspace(0.0, 1.0, 60)
    pts = np.column_stack([0.2 * np.cos(th), 0.2 * np.sin(th), 0.1 + 0.02 * th])
    out = crop_centreline(pts, 0.03, 0.13, step=0.005)
    assert len(out) == 21
    full = CentrelinePath(pts, 1.0)
    np.testing.assert_allclose(out[0], full.point_at(0.03), atol=1e-12)
    np.testing.assert_allclose(out[-1], full.point_at(0.13), atol=1e-12)
    np.testing.assert_allclose(np.hypot(out[:, 0], out[:, 1]), 0.2, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(np.diff(out, axis=0), axis=1), 0.005, rtol=1e-3)
    tail = crop_centreline(pts, 0.1, 5.0)
    np.testing.assert_allclose(tail[-1], pts[-1], atol=1e-9)
    assert np.array_equal(crop_centreline(pts, 0.0, -1.0), pts)  # the whole centreline, as given
    with pytest.raises(ValueError, match='below'):
        crop_centreline(pts, 0.15, 0.1)
