"""The compiled segment test of the planar checker against its numpy reference."""

import math

import numpy as np
import pytest

from servoplan.robot.checking import planar_kernel
from servoplan.robot.checking.planar import PlanarChecker


def _regular(cx: float, cy: float, r: float, m: int, phase: float) -> list[list[float]]:
    a = phase + 2 * math.pi * np.arange(m) / m
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1).tolist()


@pytest.fixture(scope="module")
def checker() -> PlanarChecker:
    # polygons of 3 to 8 vertices: the kernel's rows are padded to the longest
    polys = [_regular(2 + 3 * (i % 3), 2 + 3 * (i // 3), 1.0 + 0.1 * i, 3 + i, 0.3 * i) for i in range(6)]
    polys.append([[0.5, 8.0], [9.5, 8.0], [9.5, 8.2], [0.5, 8.2]])  # a thin wall
    return PlanarChecker([[0, 10], [0, 10]], polys)


def _segments(checker: PlanarChecker, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random segments, and the hard ones: through vertices, along edges (collinear, parallel just outside), points
    (A = B), starting inside a polygon."""
    A = rng.uniform(0, 10, (4000, 2))
    B = rng.uniform(0, 10, (4000, 2))
    rows_a, rows_b = [A], [B]
    for P in checker.polygons:
        for i in range(len(P)):
            v, w = P[i], P[(i + 1) % len(P)]
            d = w - v
            n = np.array([d[1], -d[0]]) / np.hypot(*d)
            far = rng.uniform(0, 10, 2)
            rows_a += [np.stack([far, v, v - d, v + 1e-6 * n - d, v, (v + w) / 2])]
            rows_b += [np.stack([v, far, w + d, w + 1e-6 * n + d, v, far])]
    return np.concatenate(rows_a), np.concatenate(rows_b)


def test_compiled_entries_equal_numpy(checker):
    A, B = _segments(checker, np.random.default_rng(3))
    run = planar_kernel.load()
    assert run is not None
    got = checker.segment_entries(A, B)
    ref = checker.segment_entries_numpy(A, B)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(ref))
    hit = ~np.isinf(ref)
    assert 0.05 < hit.mean() < 0.95  # both verdicts are exercised
    np.testing.assert_allclose(got[hit], ref[hit], rtol=0, atol=1e-12)


def test_compiled_touching_cases(checker):
    planar_kernel.load()
    P = checker.polygons[0]
    v, w = P[0], P[1]
    d = w - v
    n = np.array([d[1], -d[0]]) / np.hypot(*d)  # outward normal of edge v -> w
    A = np.stack([v - d, v + 1e-6 * n - d, v, v + 2 * n])
    B = np.stack([w + d, w + 1e-6 * n + d, v, v + 2 * n])
    t = checker.segment_entries(A, B)
    assert t[0] == pytest.approx(1 / 3)  # slides along the edge: touching from its first vertex on
    assert t[1] == math.inf  # parallel, 1e-6 outside
    assert t[2] == 0.0  # a point segment on a vertex
    assert t[3] == math.inf  # a point segment outside


def test_fallback_without_the_kernel(checker):
    A, B = _segments(checker, np.random.default_rng(4))
    planar_kernel.unload()
    try:
        assert planar_kernel.compiled() is None
        np.testing.assert_array_equal(checker.segment_entries(A, B), checker.segment_entries_numpy(A, B))
    finally:
        planar_kernel.load()


def test_compiled_bounds_equal_numpy(checker):
    """Segments that leave the bounds: the compiled bounds-aware test against the checker's numpy steps."""
    rng = np.random.default_rng(5)
    A = rng.uniform(-3, 13, (3000, 2))
    B = rng.uniform(-3, 13, (3000, 2))
    planar_kernel.load()
    got = checker._entries_in_bounds(A, B)
    planar_kernel.unload()
    try:
        ref = checker._entries_in_bounds(A, B)
    finally:
        planar_kernel.load()
    np.testing.assert_array_equal(np.isinf(got), np.isinf(ref))
    outside = ~(checker._in_bounds(A) & checker._in_bounds(B))
    assert outside.mean() > 0.3 and np.isfinite(got[outside]).all()  # every segment leaving the box is cut
    hit = ~np.isinf(ref)
    np.testing.assert_allclose(got[hit], ref[hit], rtol=0, atol=1e-12)
