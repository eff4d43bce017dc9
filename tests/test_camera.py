import numpy as np
import pytest

from mvrecon import Camera, InputError


def _cam():
    K = np.array([[500.0, 0, 319.5], [0, 510.0, 239.5], [0, 0, 1]])
    a = np.radians(20)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return Camera(K, R, [0.1, -0.2, 3.0], 640, 480)


def test_hand_computed_projection():
    K = np.array([[100.0, 0, 50], [0, 200.0, 40], [0, 0, 1]])
    cam = Camera(K, np.eye(3), [0, 0, 2], 100, 80)
    uv, z = cam.project([[1.0, 0.5, 2.0]])
    # camera point (1, 0.5, 4): u = 100 * 1/4 + 50, v = 200 * 0.5/4 + 40
    assert np.allclose(uv, [[75.0, 65.0]])
    assert np.allclose(z, [4.0])
    assert np.allclose(cam.center, [0, 0, -2])


def test_project_unproject_round_trip():
    cam = _cam()
    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, 3))
    uv, z = cam.project(X)
    assert np.allclose(cam.unproject(uv, z), X)
    o, d = cam.rays(uv)
    assert np.allclose(o + d * z[:, None], X)


def test_rays_default_grid_has_unit_camera_z():
    cam = _cam()
    o, d = cam.rays()
    assert d.shape == (640 * 480, 3)
    assert np.allclose((d @ cam.R.T)[:, 2], 1.0)
    uv, _ = cam.project(o[:1] + d[641:642] * 2.0)
    assert np.allclose(uv, [[1.0, 1.0]])


def test_look_at_sees_target_at_principal_point():
    cam = Camera.look_at([2.0, -3.0, 1.5], [0.1, 0.2, 0.3], width=321, height=241, fov_deg=45)
    uv, z = cam.project([[0.1, 0.2, 0.3]])
    assert np.allclose(uv[0], [cam.K[0, 2], cam.K[1, 2]])
    assert np.allclose(uv[0], [160.0, 120.0])
    assert z[0] > 0
    # up vector maps to image "up" (smaller v)
    uv2, _ = cam.project([[0.1, 0.2, 0.8]])
    assert uv2[0, 1] < uv[0, 1]


def test_rejects_non_rotation_and_bad_intrinsics():
    K = np.diag([100.0, 100.0, 1.0])
    with pytest.raises(InputError, match="not a rotation"):
        Camera(K, np.diag([1.0, 1.0, 1.01]), [0, 0, 0], 10, 10)
    with pytest.raises(InputError, match="not a rotation"):
        Camera(K, np.diag([1.0, 1.0, -1.0]), [0, 0, 0], 10, 10)
    with pytest.raises(InputError, match="focal"):
        Camera(np.diag([-1.0, 100.0, 1.0]), np.eye(3), [0, 0, 0], 10, 10)
    with pytest.raises(InputError, match="finite"):
        Camera(K, np.eye(3), [0, np.nan, 0], 10, 10)


def test_reorthonormalises_small_errors_with_warning():
    R = np.eye(3) + 2e-4 * np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0]])
    with pytest.warns(UserWarning, match="re-orthonormalised"):
        cam = Camera(np.diag([100.0, 100.0, 1.0]), R, [0, 0, 0], 10, 10)
    assert np.allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-12)
    # Exact rotations are kept bit for bit.
    R0 = _cam().R
    assert np.array_equal(Camera(np.diag([1.0, 1.0, 1.0]), R0, [0, 0, 0], 1, 1).R, R0)


def test_from_projection_recovers_camera():
    cam = _cam()
    back = Camera.from_projection(cam.P * 3.7, cam.width, cam.height)
    assert np.allclose(back.K, cam.K)
    assert np.allclose(back.R, cam.R)
    assert np.allclose(back.t, cam.t)


def test_scaled_keeps_pixel_centre_convention():
    cam = _cam()
    half = cam.scaled(0.5)
    X = np.array([[0.3, 0.1, 0.5]])
    uv, _ = cam.project(X)
    uv2, _ = half.project(X)
    # pixel extents: u in [-0.5, W-0.5]; halving maps u -> (u + 0.5) / 2 - 0.5
    assert np.allclose(uv2, (uv + 0.5) / 2 - 0.5)
