"""Planar polygon helpers used by the mission file and the frame check."""
from __future__ import annotations

import numpy as np
import pytest

from comms.polygon import bounding_domain, contains, distance_to_polygon_m, self_intersection, signed_area_m2

SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
# an L shape (concave): the notch [5, 10] x [5, 10] is outside
ELL = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [5.0, 5.0], [5.0, 10.0], [0.0, 10.0]])


def test_area_sign_follows_orientation():
    assert signed_area_m2(SQUARE) == pytest.approx(100.0)
    assert signed_area_m2(SQUARE[::-1]) == pytest.approx(-100.0)
    assert signed_area_m2(ELL) == pytest.approx(75.0)


def test_contains_handles_concave_polygons():
    pts = np.array([[2.0, 2.0], [7.0, 7.0], [7.0, 2.0], [2.0, 7.0], [-1.0, 5.0], [11.0, 1.0]])
    assert contains(ELL, pts).tolist() == [True, False, True, True, False, False]


def test_signed_distance():
    d = distance_to_polygon_m(SQUARE, [[5.0, 5.0], [5.0, 1.0], [13.0, 14.0], [-2.0, 5.0]])
    assert d == pytest.approx([-5.0, -1.0, 5.0, 2.0])
    assert distance_to_polygon_m(ELL, [[7.0, 7.0]])[0] == pytest.approx(2.0)  # in the notch


@pytest.mark.parametrize("poly, hit", [
    (SQUARE, None),
    (ELL, None),
    (np.array([[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]]), (0, 2)),  # bow tie
    (np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [5.0, 0.0], [0.0, 10.0]]), (0, 2)),  # touches an edge
])
def test_self_intersection(poly, hit):
    assert self_intersection(poly) == hit


def test_bounding_domain():
    assert bounding_domain(ELL) == (0.0, 10.0, 0.0, 10.0)
