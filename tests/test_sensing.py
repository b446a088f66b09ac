"""Camera footprints and the detector's false-positive (α) and false-negative (β) rates."""

import math

import numpy as np
import pytest

from cosim.agents.camera import Cameras, footprint_corners, footprint_half_sizes, in_footprint


def test_footprint_size_at_lab_altitude():
    along, across = footprint_half_sizes(20.0, (64.0, 50.0))
    assert 2 * across == pytest.approx(2 * 20 * math.tan(math.radians(32)))  # ~25.0 m
    assert 2 * along == pytest.approx(2 * 20 * math.tan(math.radians(25)))  # ~18.65 m
    assert 24.9 < 2 * across < 25.1 and 18.5 < 2 * along < 18.8


def test_in_footprint_rotates_with_yaw():
    xy = np.array([[0.0, 0.0], [0.0, 0.0]])
    yaw = np.array([0.0, math.pi / 2])
    alt = np.array([20.0, 20.0])
    along, across = footprint_half_sizes(20.0, (64, 50))
    # a point just inside along the heading of UAV 0 (x axis) is outside UAV 1's (heading y: x is across)
    pts = np.array([[[along - 0.1, 0.0], [0.0, across - 0.1], [along + 0.1, 0.0], [0.0, across + 0.1]],
                    [[along - 0.1, 0.0], [0.0, across - 0.1], [across - 0.1, 0.0], [across + 0.1, 0.0]]])
    inside = in_footprint(pts, xy, yaw, alt, (64, 50))
    assert inside[0].tolist() == [True, True, False, False]
    assert inside[1].tolist() == [True, False, True, False]
    corners = footprint_corners(xy, yaw, alt, (64, 50))
    assert corners.shape == (2, 4, 2)
    # corners lie on the boundary: nudged towards the centre they are inside
    nudged = corners * 0.99
    assert in_footprint(nudged, xy, yaw, alt, (64, 50)).all()
    assert not in_footprint(corners * 1.01, xy, yaw, alt, (64, 50)).any()


def test_detector_rates():
    """P(z=1 | inside) = 1 - β and P(z=1 | outside) = α (eq. 30-33)."""
    alpha, beta = 0.05, 0.2
    cam = Cameras(alpha, beta, (64, 50), np.random.default_rng(3))
    n = 200_000
    inside = np.zeros(n, dtype=bool)
    inside[: n // 2] = True
    z = cam.observe(inside)
    p_in = z[inside].mean()
    p_out = z[~inside].mean()
    se = math.sqrt(0.25 / (n / 2))
    assert abs(p_in - (1 - beta)) < 5 * se
    assert abs(p_out - alpha) < 5 * se


def test_likelihood_table():
    cam = Cameras(0.01, 0.05, (64, 50), np.random.default_rng(0))
    z = np.array([1, 0])
    inside = np.array([[True, False], [True, False]])
    lk = cam.likelihood(z, inside)
    np.testing.assert_allclose(lk, [[0.95, 0.01], [0.05, 0.99]])


def test_footprints_contain_equals_in_footprint():
    from cosim.agents.camera import footprints_contain

    rng = np.random.default_rng(5)
    xyz = np.c_[rng.random((50, 2)) * 100, rng.uniform(10, 40, 50)]
    yaw = rng.uniform(-np.pi, np.pi, 50)
    along, across = footprint_half_sizes(xyz[:, 2], (64.0, 50.0))
    for _ in range(20):
        p = rng.random(2) * 100
        got = footprints_contain(p[0], p[1], xyz, yaw, along, across)
        want = in_footprint(np.repeat(p[None], 50, axis=0), xyz[:, :2], yaw, xyz[:, 2], (64.0, 50.0))
        np.testing.assert_array_equal(got, want)
    assert footprints_contain(*xyz[3, :2], xyz, yaw, along, across)[3]  # the point below a UAV


def test_look_and_detect_equal_the_numpy_steps():
    """The run loop's compiled camera step (footprints and containment in one pass; the detections and their
    likelihood factors in another) gives the numpy functions' values exactly and draws the same numbers."""
    from cosim.agents.camera import footprints_contain

    rng = np.random.default_rng(8)
    for U in (1, 4, 9):
        xyz = np.column_stack([rng.uniform(-60, 60, (U, 2)), rng.uniform(10, 80, U)])
        yaw = rng.uniform(-math.pi, math.pi, U)
        a, b = Cameras(0.05, 0.2, (64.0, 50.0), np.random.default_rng(U)), Cameras(0.05, 0.2, (64.0, 50.0),
                                                                                    np.random.default_rng(U))
        for k in range(30):
            x, y = rng.uniform(-60, 60, 2)
            along, across, inside = a.look(x, y, xyz, yaw)
            ha, hc = footprint_half_sizes(xyz[:, 2], (64.0, 50.0))
            np.testing.assert_array_equal(along, ha)
            np.testing.assert_array_equal(across, hc)
            np.testing.assert_array_equal(inside, footprints_contain(x, y, xyz, yaw, ha, hc))
            inside |= rng.random(U) < 0.3  # detections of both kinds
            z, lk_in, lk_out = a.detect(inside)
            z_ref = b.observe(inside)
            np.testing.assert_array_equal(z, z_ref)
            assert z.dtype == z_ref.dtype
            for got, want in zip((lk_in, lk_out), b.factors(z_ref)):
                np.testing.assert_array_equal(got, want)
        assert a.rng.random() == b.rng.random()  # the same draws in all


def test_the_cameras_keep_only_a_constant_sensors_rates():
    """The frame kernel keeps the rates of a sensor whose rates are constant (the paper's BinarySensor) and asks
    any other at every frame: a BinarySensor subclass with rates of its own is not constant, and its frames follow
    the cameras' heights from one frame to the next."""
    import numpy as np

    from cosim.agents.camera import Cameras
    from cosim.agents.sensor import BinarySensor

    class Higher(BinarySensor):  # β grows with height
        def rates(self, alt_m):
            alt = np.asarray(alt_m, dtype=float)
            return np.full(alt.shape, self.alpha), np.minimum(self.beta + alt / 1000.0, 0.9)

    assert BinarySensor(0.01, 0.05).constant and not Higher(0.01, 0.05).constant
    far = (1e6, 1e6)  # the target outside every footprint: z = 0 unless a false positive (α tiny)
    for sensor, betas in ((BinarySensor(1e-9, 0.05), (0.05, 0.05)), (Higher(1e-9, 0.05), (0.07, 0.09))):
        cams = Cameras(1e-9, 0.05, (64.0, 50.0), np.random.default_rng(0), sensor=sensor)
        for h, beta in zip((20.0, 40.0), betas):
            xyz = np.array([[0.0, 0.0, h], [10.0, 0.0, h]])
            fr, inside, _ = cams.take(0.0, *far, 0, xyz, np.zeros(2))
            assert not inside.any() and (fr.z == 0).all()
            np.testing.assert_allclose(fr.lk_in, beta)  # p(z = 0 | inside) = β at this frame's height
