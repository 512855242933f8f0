"""Tests of the 2-D point robot's exact checker (touching counts as collision)."""

import numpy as np
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking import planar_kernel
from servoplan.robot.checking.planar import PlanarChecker

SQUARE = [[2, 2], [4, 2], [4, 4], [2, 4]]


@pytest.fixture(autouse=True, params=["numpy", "compiled"])
def segment_test(request):
    """Every test here runs on both segment tests: numpy's and the compiled kernel."""
    loaded = planar_kernel.compiled() is not None
    planar_kernel.load() if request.param == "compiled" else planar_kernel.unload()
    yield request.param
    planar_kernel.load() if loaded else planar_kernel.unload()


def checker() -> PlanarChecker:
    return PlanarChecker([[0, 10], [0, 10]], [SQUARE, [[6, 1], [9, 1], [7.5, 3]]])


def test_points_inside_on_boundary_and_outside():
    c = checker()
    assert not c.is_valid([3, 3])
    assert not c.is_valid([4, 3])  # on an edge: touching collides
    assert not c.is_valid([2, 2])  # on a vertex
    assert c.is_valid([4.001, 3])
    assert not c.is_valid([11, 3])  # outside the bounds
    assert c.is_valid([10, 10])  # the bounds are closed
    np.testing.assert_array_equal(c.is_valid_batch([[1, 1], [3, 3], [7.5, 2], [5, 5]]), [True, False, False, True])


def test_segment_exact_entry_point():
    c = checker()
    m = c.first_collision([0, 3], [10, 3])
    assert not m.valid and m.first_invalid == pytest.approx([2, 3], abs=1e-6) and m.fraction == pytest.approx(0.2)
    assert c.is_valid(m.last_valid) or np.allclose(m.last_valid, m.first_invalid, atol=1e-6)
    # jumps a thin gap a sampled check at step 0.5 would miss: exact finds it
    thin = PlanarChecker([[0, 10], [0, 10]], [[[5, 0], [5.01, 0], [5.01, 10], [5, 10]]])
    assert not thin.check_motion([4.8, 5], [5.2, 5], step=0.5)


def test_touching_cases_are_collisions():
    c = checker()
    assert not c.check_motion([3, 5], [5, 3])  # grazes the vertex (4, 4)
    assert not c.check_motion([0, 4], [10, 4])  # slides along the top edge (collinear)
    assert c.check_motion([4, 0], [4, 1.99])  # stops short of the vertex (4, 2)
    assert not c.check_motion([4, 0], [4, 2])  # ends on the vertex
    assert c.check_motion([3, 5.0001], [5.0001, 3])  # passes just outside the vertex


def test_clearance_and_vertices():
    c = checker()
    assert c.clearance([5, 3]) == pytest.approx(1.0)
    assert c.clearance([3, 3]) == pytest.approx(-1.0)
    assert c.clearance([5, 5]) == pytest.approx(np.sqrt(2))
    assert c.obstacle_vertices().shape == (7, 2)
    c.reset_counters()
    c.is_valid([1, 1])
    c.check_motion([1, 1], [1, 2])
    assert c.counters.configs == 1 and c.counters.motions == 1


@pytest.mark.parametrize(
    "poly, words",
    [
        ([[0, 0], [1, 0]], "at least 3"),
        ([[0, 0], [0, 1], [1, 0]], "counter-clockwise"),
        ([[0, 0], [2, 0], [1, 0.2], [2, 2], [0, 2]], "not convex"),
        ([[0, 0], [1, 0], [float("nan"), 1]], "finite"),
        ([[0, 0], [1, 1], [2, 2]], "zero area"),
    ],
)
def test_bad_polygons_name_the_field(poly, words):
    with pytest.raises(InvalidRequest, match=words) as err:
        PlanarChecker([[0, 10], [0, 10]], [SQUARE, poly])
    assert err.value.field == "scene.polygons[1]"


def test_bad_bounds():
    for b in (None, [[0, 1]], [[1, 0], [0, 1]], [[0, float("inf")], [0, 1]]):
        with pytest.raises(InvalidRequest) as err:
            PlanarChecker(b, [])
        assert err.value.field.startswith("bounds")


def test_batch_segment_and_point_tests_agree_with_the_scalar_ones():
    polys = [SQUARE, [[6, 6], [8, 6], [7, 8]]]
    c = PlanarChecker([[0, 10], [0, 10]], polys)
    rng = np.random.default_rng(3)
    A, B = rng.uniform(-0.5, 10.5, (400, 2)), rng.uniform(0, 10, (400, 2))
    V = np.concatenate(c.polygons)
    A[:20], B[10:30], B[30:35] = V[rng.integers(0, len(V), 20)], V[rng.integers(0, len(V), 20)], A[30:35]
    A[40:45] = [[2, 2], [2, 4], [4, 4], [6, 6], [8, 6]]  # along edges / through vertices (touching collides)
    B[40:45] = [[4, 2], [4, 4], [4, 2], [8, 6], [7, 8]]
    valid, frac, hit = c.first_collision_batch(A, B)
    assert 0 < valid.mean() < 1 and not valid[40:45].any()
    for i in range(len(A)):
        m = c.first_collision(A[i], B[i])
        assert m.valid == valid[i]
        if not m.valid:
            assert frac[i] == pytest.approx(m.fraction, abs=1e-12)
            np.testing.assert_allclose(hit[i], m.first_invalid, atol=1e-12)
    pv, sv, sh = c.check_points_and_segments(A[:100], A, B)
    np.testing.assert_array_equal(pv, c.is_valid_batch(A[:100]))
    np.testing.assert_array_equal(sv, valid)
    np.testing.assert_array_equal(np.isnan(sh), np.isnan(hit))
    c.reset_counters()
    c.check_points_and_segments(A[:3], A[:5], B[:5])
    assert (c.counters.configs, c.counters.motions) == (3, 5)
    np.testing.assert_array_equal(c.segments_free(A, B), valid)  # the same verdicts, no entry points
    c.reset_counters()
    c.segments_free(A[:7], B[:7])
    assert c.counters.motions == 7
    for fn in (c.first_collision_batch, c.segments_free):
        for bad in ([[0, float("nan")]], [[0, float("inf")]], [[-float("inf"), 1]]):
            with pytest.raises(InvalidRequest) as err:
                fn(bad, [[1, 1]])
            assert err.value.field == "Q0"
        with pytest.raises(InvalidRequest) as err:
            fn([[0, 1]], [[1, 1], [2, 2]])
        assert err.value.field == "Q1"


def _signed_distance(polys: list[np.ndarray], P: np.ndarray) -> np.ndarray:
    """Reference (written apart from the checker): max over each polygon's edges of the distance of P (n, 2) to
    the edge's line, outward positive; then the min over polygons. <= 0: in or on some polygon."""
    out = np.full(P.shape[0], np.inf)
    for V in polys:
        d = np.full(P.shape[0], -np.inf)
        for i in range(len(V)):
            a, b = V[i], V[(i + 1) % len(V)]
            e = b - a
            d = np.maximum(d, (e[0] * (P[:, 1] - a[1]) - e[1] * (P[:, 0] - a[0])) / -np.hypot(*e))
        out = np.minimum(out, d)
    return out


def test_exact_segment_tests_agree_with_dense_sampling_on_polygons_of_3_to_6_vertices():
    # polygons with different vertex counts: the checker pads each one's half-planes to the largest count
    polys = [np.array(p, dtype=float) for p in (
        [[1, 1], [3, 1], [2, 2.5]],
        [[5, 1], [7, 1], [7, 3], [5, 3]],
        [[1, 5], [2.5, 4.5], [3.5, 5.5], [2.5, 7], [1, 6.5]],
        [[7, 6], [8, 5.5], [9, 6], [9, 7.5], [8, 8], [7, 7.5]],
    )]
    c = PlanarChecker([[0, 10], [0, 10]], [p.tolist() for p in polys])
    rng = np.random.default_rng(11)
    A, B = rng.uniform(0, 10, (300, 2)), rng.uniform(0, 10, (300, 2))
    valid, frac, hit = c.first_collision_batch(A, B)
    assert 0.2 < valid.mean() < 0.8
    s = np.linspace(0, 1, 2001)
    for i in range(len(A)):
        P = A[i] + s[:, None] * (B[i] - A[i])
        sd = _signed_distance(polys, P)
        if valid[i]:
            assert sd.min() > -1e-9, i  # no sampled point inside any polygon
        else:
            assert _signed_distance(polys, hit[i][None, :])[0] <= 1e-6, i  # the entry point touches a polygon
            assert sd[s < frac[i] - 1e-6].min(initial=np.inf) > -1e-9, i  # and nothing before it does
            assert sd.min() <= 1e-6, i
    np.testing.assert_array_equal(c.is_valid_batch(A), _signed_distance(polys, A) > c.eps)
    V = np.concatenate(polys)  # vertices and edge midpoints: on the boundary, so in collision
    on = np.concatenate([V, 0.5 * (V + np.concatenate([np.roll(p, -1, axis=0) for p in polys]))])
    for P in (A, on):
        np.testing.assert_array_equal([c.is_valid(q) for q in P], c.is_valid_batch(P))  # scalar = batch
    assert not any(c.is_valid(q) for q in on)
