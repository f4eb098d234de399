import math

import numpy as np
import pytest

from priboot.map.geometry import (
    centre_from_front,
    footprint_corners,
    front_from_centre,
    nav_deg_from_yaw,
    project_onto_polyline,
    wrap_angle_rad,
    yaw_from_nav_deg,
)


@pytest.mark.parametrize(
    ("nav_deg", "yaw_rad"),
    [
        (0.0, math.pi / 2),
        (90.0, 0.0),
        (180.0, -math.pi / 2),
        (270.0, math.pi),
        (45.0, math.pi / 4),
        (315.0, 3 * math.pi / 4),
    ],
)
def test_navigation_angle_and_yaw_convert_both_ways(nav_deg, yaw_rad):
    assert yaw_from_nav_deg(nav_deg) == pytest.approx(yaw_rad)
    assert nav_deg_from_yaw(yaw_rad) == pytest.approx(nav_deg % 360.0)


def test_yaw_is_wrapped_and_nav_angle_in_0_360():
    assert wrap_angle_rad(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle_rad(-math.pi) == pytest.approx(math.pi)
    assert nav_deg_from_yaw(-math.pi / 2 - 2 * math.pi) == pytest.approx(180.0)
    angles = np.linspace(-720, 720, 97)
    assert np.all(
        (nav_deg_from_yaw(yaw_from_nav_deg(angles)) >= 0) & (nav_deg_from_yaw(yaw_from_nav_deg(angles)) < 360)
    )


def test_front_bumper_is_half_a_length_ahead_of_the_centre():
    # A 4 m car at (10, 20) facing north: bumper at (10, 22).
    fx, fy = front_from_centre(10.0, 20.0, math.pi / 2, 4.0)
    assert (fx, fy) == pytest.approx((10.0, 22.0))
    # Facing south-west: bumper back towards the origin by 2 m along the diagonal.
    fx, fy = front_from_centre(0.0, 0.0, -3 * math.pi / 4, 4.0)
    assert (fx, fy) == pytest.approx((-math.sqrt(2), -math.sqrt(2)))
    cx, cy = centre_from_front(fx, fy, -3 * math.pi / 4, 4.0)
    assert (cx, cy) == pytest.approx((0.0, 0.0))


def test_footprint_corners_front_left_first():
    corners = footprint_corners(np.array([[0.0, 0.0, math.pi / 2]]), np.array([[4.0, 2.0]]))[0]
    # Facing north: front-left is north-west.
    np.testing.assert_allclose(corners, [[-1, 2], [1, 2], [1, -2], [-1, -2]], atol=1e-12)


def test_projection_gives_arc_length_and_signed_offset():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    arc, offset, seg = project_onto_polyline(np.array([[4.0, 1.0], [11.0, 5.0]]), line)
    np.testing.assert_allclose(arc, [4.0, 15.0])
    np.testing.assert_allclose(offset, [1.0, -1.0])  # left of the first leg, right of the second
    assert seg.tolist() == [0, 1]
