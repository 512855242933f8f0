"""Free tables of robot-robot pairs: a cell marked free is free everywhere in it (corners included), the kernel
skips the pair there and still gives the exact verdicts, and a table is built once per robot and kept on disk."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from servoplan.robot.checking import pair_tables
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.checking.spheres import SphereCollisionChecker, flags_numpy
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Scene


@pytest.fixture(scope="module")
def ur5():
    """The example-robot-data UR5: its upper arm and wrist 1, and its shoulder and forearm, have two joints between
    them and their spheres touch on more than ``TABLE_SHARE`` of random configurations."""
    robot = load_robot("ur5")
    return robot, SphereCollisionChecker(robot, Scene()), CollisionChecker(robot, Scene())


def _pair_id(checker: CollisionChecker, geoms: tuple[int, int]) -> int:
    for pid, p in enumerate(checker._gmodel.collisionPairs):
        if (int(p.first), int(p.second)) == geoms:
            return pid
    raise AssertionError(geoms)


def _cell_points(table: pair_tables.PairTable, q0: np.ndarray, cells: np.ndarray, rng: np.random.Generator,
                 at_corners: bool) -> np.ndarray:
    """Configurations in the given cells (k, 2): their corners (the points farthest from the proof's centre), or
    uniform inside; the other joints from ``q0``."""
    Q = np.tile(q0, (cells.shape[0], 1))
    for k, qi in enumerate(table.q):
        u = rng.integers(0, 2, size=cells.shape[0]).astype(float) if at_corners else rng.uniform(size=cells.shape[0])
        Q[:, qi] = table.lo[k] + (cells[:, k] + u) * table.width[k]
    return Q


def test_a_free_cell_is_free_everywhere_in_it(ur5):
    robot, checker, exact = ur5
    tables = checker.stage.tables
    names = {(checker.stage.cover.names[a], checker.stage.cover.names[b]) for a, b in (t.geoms for t in tables)}
    assert {("upper_arm_link_0", "wrist_1_link_0"), ("shoulder_link_0", "forearm_link_0")} <= names
    model, gm = exact._model, exact._gmodel
    data, gd = model.createData(), CollisionChecker._history_free(gm.createData())
    rng = np.random.default_rng(3)
    for t in [t for t in tables if len(t.q) == 2]:  # (the one-joint table here is free everywhere: a test below)
        assert 0.5 < t.free_share < 1.0, t.free_share  # it proves most of the map, and not the contacts
        pid = _pair_id(exact, t.geoms)
        free_cells = np.argwhere(t.free == 1)
        # the cells bordering unproven ones are where a wrong proof would show: take those first
        edge = free_cells[[not t.free[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2].all() for i, j in free_cells]]
        pick = np.concatenate([edge[rng.choice(len(edge), 600)], free_cells[rng.choice(len(free_cells), 200)]])
        q0 = robot.random_configurations(rng, 1)[0]
        for at_corners in (True, False):
            Q = _cell_points(t, q0, pick, rng, at_corners)
            if not at_corners:  # a corner is in four closed cells (the lookup picks one); an inner point in one
                assert t.lookup(Q).all()
            for q in Q:
                pin.updateGeometryPlacements(model, data, gm, gd, q)
                assert not pin.computeCollision(gm, gd, pid), (t.geoms, q)
        # and the table is not vacuous: some unproven cell holds a real contact
        unproven = np.argwhere(t.free == 0)
        Q = _cell_points(t, q0, unproven[rng.choice(len(unproven), 400)], rng, False)
        hits = 0
        for q in Q:
            pin.updateGeometryPlacements(model, data, gm, gd, q)
            hits += bool(pin.computeCollision(gm, gd, pid))
        assert hits > 0


def test_an_axial_table_holds_for_every_turn_of_its_first_joint(ur5):
    """The example UR5's shoulder and forearm are moved apart by the shoulder lift and the elbow; the shoulder is
    replaced by the cylinder about the lift's axis that contains it, so the table runs over the elbow alone. Its
    free cells are free under coal at any lift (border cells first, corners and interiors, every other joint random);
    the cylinder contains every vertex of the shoulder; and building it took a few hundred distances."""
    robot, checker, exact = ur5
    names = checker.stage.cover.names
    axial = [t for t in checker.stage.tables if t.any_q >= 0]
    assert [(names[a], names[b]) for a, b in (t.geoms for t in axial)] == [("shoulder_link_0", "forearm_link_0")]
    t = axial[0]
    assert len(t.q) == 1 and t.any_q != t.q[0] and pair_tables.AXIAL_SHARE <= t.free_share < 1.0
    assert t.calls < 2 * t.n[0]
    pid = _pair_id(exact, t.geoms)
    model, gm = exact._model, exact._gmodel
    lever = exact.swept_certifier().pair_lever[pid]
    stand_gm, q1, q2 = pair_tables.axial_stand_in(model, gm, pid, lever)
    assert (q1, q2) == (t.any_q, t.q[0])
    # the stand-in contains the body: every vertex of the shoulder inside the cylinder, at any configuration
    data = model.createData()
    rng = np.random.default_rng(6)
    cyl, body = stand_gm.geometryObjects[0], gm.geometryObjects[t.geoms[0]]
    V = np.asarray(body.geometry.vertices(), dtype=float)
    for q in robot.random_configurations(rng, 5):
        pin.forwardKinematics(model, data, q)
        Mc = data.oMi[int(cyl.parentJoint)] * cyl.placement
        Mb = data.oMi[int(body.parentJoint)] * body.placement
        P = (V @ np.asarray(Mb.rotation).T + np.asarray(Mb.translation) - np.asarray(Mc.translation)) \
            @ np.asarray(Mc.rotation)  # the vertices in the cylinder's frame
        assert np.all(np.hypot(P[:, 0], P[:, 1]) <= cyl.geometry.radius + 1e-12)
        assert np.all(np.abs(P[:, 2]) <= cyl.geometry.halfLength + 1e-12)
    gd = CollisionChecker._history_free(gm.createData())
    free_cells = np.flatnonzero(t.free[:, 0] == 1)
    edge = free_cells[[not t.free[max(i - 1, 0):i + 2, 0].all() for i in free_cells]]
    assert edge.size
    pick = np.concatenate([edge[rng.choice(len(edge), 300)], free_cells[rng.choice(len(free_cells), 300)]])
    for at_corners in (True, False):
        Q = robot.random_configurations(rng, pick.size)
        Q[:, t.q[0]] = _cell_points(t, Q[0], pick[:, None], rng, at_corners)[:, t.q[0]]
        if not at_corners:
            assert t.lookup(Q).all()
        for q in Q:
            pin.updateGeometryPlacements(model, data, gm, gd, q)
            assert not pin.computeCollision(gm, gd, pid), q


def test_the_kernel_skips_a_pair_in_its_free_cells_and_verdicts_stay_exact(ur5):
    robot, checker, exact = ur5
    stage = checker.stage
    rng = np.random.default_rng(8)
    Q = robot.random_configurations(rng, 3000)
    with_tables = stage.flags(Q)
    assert np.array_equal(with_tables, flags_numpy(stage, Q))  # the compiled kernel and the reference agree
    assert np.array_equal(checker.is_valid_batch(Q), exact.is_valid_batch(Q))
    ids = {_pair_id(exact, t.geoms) for t in stage.tables}

    def listed(amb: np.ndarray, namb: np.ndarray) -> int:  # how often coal is asked to settle a table's pair
        return sum(len(ids & set(amb[i, :namb[i]].tolist())) for i in range(len(namb)))

    _, out, amb, namb = stage.classify(Q)
    kept = list(stage.tables)
    try:
        stage.set_tables([])
        without = stage.flags(Q)
        _, out0, amb0, namb0 = stage.classify(Q)
        assert np.array_equal(checker.is_valid_batch(Q), exact.is_valid_batch(Q))
    finally:
        stage.set_tables(kept)
    assert np.all(with_tables <= without) and np.all(out <= out0)  # a table only ever clears a pair
    # it clears a good share of the pairs the spheres could not tell (most touches left are real contacts here; on
    # the MBM UR5 with its gripper, the forearm and wrist 2 went from 35 000 coal tests to 600 on an MBM sample), and
    # coal finds each pair it cleared apart
    assert listed(amb, namb) < 0.85 * listed(amb0, namb0), (listed(amb, namb), listed(amb0, namb0))
    model, gm = exact._model, exact._gmodel
    data, gd = model.createData(), CollisionChecker._history_free(gm.createData())
    for i in np.flatnonzero(namb0 > 0)[:400].tolist():
        for pid in (ids & set(amb0[i, :namb0[i]].tolist())) - set(amb[i, :namb[i]].tolist()):
            pin.updateGeometryPlacements(model, data, gm, gd, Q[i])
            assert not pin.computeCollision(gm, gd, int(pid))
    # padded (interval) tests do not use the tables: a cell proves points, not intervals around them
    pad = stage.interval_pad(np.full(robot.nq, 0.05), 0.5)
    assert np.array_equal(stage.flags(Q[:500], pad), flags_numpy(stage, Q[:500], pad))


def test_a_table_is_built_once_and_read_back_from_disk(ur5, tmp_path, monkeypatch):
    robot, checker, exact = ur5
    t = checker.stage.tables[0]
    pid = _pair_id(exact, t.geoms)
    lever = exact.swept_certifier().pair_lever[pid]
    q0 = np.clip(np.zeros(robot.nq), exact.lower, exact.upper)
    monkeypatch.setenv("SERVOPLAN_CACHE_DIR", str(tmp_path))
    first = pair_tables.build_pair_table(exact._model, exact._gmodel, pid, lever, q0, max_calls=t.calls + 1)
    assert first is not None and list(tmp_path.rglob("table-*.npz"))
    calls = []
    monkeypatch.setattr(pair_tables, "_quadtree", lambda *a, **k: calls.append(1))
    again = pair_tables.build_pair_table(exact._model, exact._gmodel, pid, lever, q0, max_calls=t.calls + 1)
    assert not calls and again is not None and np.array_equal(again.free, first.free) and again.calls == first.calls
    assert np.array_equal(first.free, t.free)  # same pair, same grid: the checker's own table


def test_the_hulls_measured_first_leave_the_table_of_the_meshes(ur5, monkeypatch):
    """The quadtree measures a cell on the pair's convex hulls first and on the meshes only where the hulls do not
    prove it: the same free cells for the same budget as the meshes alone, with fewer mesh distances."""
    from servoplan.robot.checking import mesh

    robot, checker, exact = ur5
    t = next(t for t in checker.stage.tables if len(t.q) == 2)
    pid = _pair_id(exact, t.geoms)
    lever = exact.swept_certifier().pair_lever[pid]
    q0 = np.clip(np.zeros(robot.nq), exact.lower, exact.upper)
    monkeypatch.setenv("SERVOPLAN_CACHE_DIR", "off")
    mesh_calls = []
    distance = pin.computeDistance
    monkeypatch.setattr(pin, "computeDistance", lambda *a: (mesh_calls.append(1), distance(*a))[1])
    budget = t.calls + 1  # the whole table, as the checker built it
    hulls_first = pair_tables.build_pair_table(exact._model, exact._gmodel, pid, lever, q0, max_calls=budget)
    with_hulls = len(mesh_calls)
    monkeypatch.setattr(mesh, "geometry_hull", lambda geom: None)
    meshes = pair_tables.build_pair_table(exact._model, exact._gmodel, pid, lever, q0, max_calls=budget)
    assert hulls_first is not None and meshes is not None
    assert np.array_equal(hulls_first.free, meshes.free) and hulls_first.calls == meshes.calls == t.calls
    assert np.array_equal(meshes.free, t.free) and 0 < meshes.free.sum() < meshes.free.size
    assert len(mesh_calls) - with_hulls == t.calls and with_hulls < 0.4 * t.calls


def test_pairs_with_more_joints_or_none_get_no_table(ur5):
    _, _, exact = ur5
    sw = exact.swept_certifier()
    q0 = np.clip(np.zeros(exact.nq), exact.lower, exact.upper)
    by_joints = {int((row > 0).sum()): pid for pid, row in enumerate(sw.pair_lever)}
    assert 3 in by_joints
    assert pair_tables.build_pair_table(exact._model, exact._gmodel, by_joints[3], sw.pair_lever[by_joints[3]],
                                        q0) is None
    pid = by_joints[min(by_joints)]
    # a budget smaller than the first grid builds nothing rather than a table that proves nothing
    assert pair_tables.build_pair_table(exact._model, exact._gmodel, pid, sw.pair_lever[pid], q0, max_calls=10) is None


def test_a_pair_free_over_its_whole_range_leaves_the_kernel(ur5):
    """The UR5's wrist 2 and ee link turn about one joint and never meet: their table is free everywhere, so the
    kernel no longer tests them (nor does the spheres' interval certification), and the verdicts stay exact."""
    robot, checker, exact = ur5
    stage = checker.stage
    names = stage.cover.names
    whole = [t for t in stage.tables if t.free.all()]
    assert [(names[a], names[b]) for a, b in (t.geoms for t in whole)] == [("wrist_2_link_0", "ee_link_0")]
    a, b = whole[0].geoms
    kernel = {(stage.kcover_origin(x), stage.kcover_origin(y)) for x, y in stage.self_pairs.tolist()}
    cert = {(stage.kcover_origin(x), stage.kcover_origin(y)) for x, y in stage.cert_pairs.tolist()}
    assert (a, b) not in kernel and (a, b) not in cert and (a, b) in {tuple(p) for p in stage.all_self_pairs.tolist()}
    assert len(kernel) == len(stage.all_self_pairs) - 1
    pid = _pair_id(exact, (a, b))
    model, gm = exact._model, exact._gmodel
    data, gd = model.createData(), CollisionChecker._history_free(gm.createData())
    for q in robot.random_configurations(np.random.default_rng(4), 300):
        pin.updateGeometryPlacements(model, data, gm, gd, q)
        assert not pin.computeCollision(gm, gd, pid)


def _crossing(t: pair_tables.PairTable, q0: np.ndarray, cell: tuple[int, int], to: tuple[int, int],
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """An interval (centre, direction, half-width fraction) from inside ``cell`` to inside the neighbouring cell
    ``to`` (each index differs by 0 or 1) of the 2-D table ``t``, shorter than a cell on both axes."""
    a, b = np.empty(2), np.empty(2)
    for k in range(2):
        if cell[k] == to[k]:
            a[k] = b[k] = cell[k] + rng.uniform(0.3, 0.7)
        else:  # crossing the boundary between the two cells
            edge = max(cell[k], to[k])
            a[k], b[k] = (edge - 0.2, edge + 0.2) if to[k] > cell[k] else (edge + 0.2, edge - 0.2)
    qa, qb = q0.copy(), q0.copy()
    for k, qi in enumerate(t.q):
        qa[qi] = t.lo[k] + a[k] * t.width[k]
        qb[qi] = t.lo[k] + b[k] * t.width[k]
    return 0.5 * (qa + qb), qb - qa, 0.5


def test_an_interval_across_free_cells_is_proven_and_one_reaching_an_unproven_cell_is_not(ur5):
    """``interval_tables`` proves an interval whose box of cells is free, also where it crosses from one free cell
    into another (most of the forearm-wrist 2 tests an MBM UR5's certificate sent to coal), and no interval that
    reaches an unproven cell, a mixed corner of a diagonal crossing included; the intervals it proves are apart
    under coal on a dense scan."""
    robot, checker, exact = ur5
    stage = checker.stage
    model, gm = exact._model, exact._gmodel
    data, gd = model.createData(), CollisionChecker._history_free(gm.createData())
    rng = np.random.default_rng(11)
    t = next(t for t in stage.tables if len(t.q) == 2 and t.any_q < 0)
    pid = stage.pair_id[tuple(t.geoms)]
    F = t.free.astype(bool)
    n0, n1 = F.shape
    block = F[:-1, :-1] & F[1:, :-1] & F[:-1, 1:] & F[1:, 1:]  # (i, j): the 2x2 cells from (i, j) all free
    free = np.argwhere(block[1:-1, 1:-1]) + 1
    edge = np.argwhere(F[1:-2, 1:-2] & ~F[2:-1, 1:-2]) + 1  # a free cell whose neighbour along axis 0 is not
    assert len(free) > 100 and len(edge) > 20
    q0 = robot.random_configurations(rng, 1)[0]
    cases = [((i, j), (i + 1, j + int(rng.integers(0, 2))), True) for i, j in free[rng.choice(len(free), 40)]]
    cases += [((i, j), (i + 1, j), False) for i, j in edge[rng.choice(len(edge), 20)]]
    for cell, to, expect in cases:
        M, D, h = _crossing(t, q0, cell, to, rng)
        assert bool(stage.interval_tables(M[None], D, h)[pid][0]) == expect, (cell, to)
        if expect:
            for s in np.linspace(-h, h, 25):
                pin.updateGeometryPlacements(model, data, gm, gd, M + s * D)
                assert not pin.computeCollision(gm, gd, pid), (cell, to, s)
    # a diagonal crossing between two free cells whose mixed corner is not proven: the motion may pass through it;
    # the compiled interval test reads it so too (crossings where the pair's padded spheres touch, so that it reads
    # the table)
    crossings = []
    for i, j in free[rng.choice(len(free), 300)]:
        diagonal = _crossing(t, q0, (i, j), (i + 1, j + 1), rng)
        straight = _crossing(t, q0, (i, j + 1), (i + 1, j + 1), rng)  # and the straight one beside it
        if _kernel_leaves_open(stage, *diagonal, pid) is False and _kernel_leaves_open(stage, *straight, pid) is False:
            crossings.append(((i, j), diagonal, straight))
        if len(crossings) == 10:
            break
    assert len(crossings) == 10
    kept = list(stage.tables)
    holed = t.free.copy()
    for (i, j), _, _ in crossings:
        holed[i + 1, j] = 0  # marking a cell unproven is always sound: the spheres and coal decide it then
    try:
        stage.set_tables([dataclasses.replace(x, free=holed) if x is t else x for x in kept])
        for (i, j), (M, D, h), straight in crossings:
            assert not stage.interval_tables(M[None], D, h)[pid][0], (i, j)
            assert _kernel_leaves_open(stage, M, D, h, pid), (i, j)
            assert stage.interval_tables(straight[0][None], *straight[1:])[pid][0], (i, j)
            assert _kernel_leaves_open(stage, *straight, pid) is False, (i, j)
    finally:
        stage.set_tables(kept)


def _kernel_leaves_open(stage, M: np.ndarray, D: np.ndarray, h: float, pid: int) -> bool | None:
    """Whether the compiled interval test leaves pair ``pid`` open on the interval around M (``None``: its padded
    spheres do not touch there, so the table is not read)."""
    _, amb0, namb0 = _without_interval_tables(stage, M[None], D, h)
    if pid not in amb0[0, :namb0[0]].tolist():
        return None
    _, amb, namb = stage.interval_classify(M[None], D, h)
    return pid in amb[0, :namb[0]].tolist()


def _without_interval_tables(stage, Q: np.ndarray, D: np.ndarray, h: float):
    """``interval_classify`` with the free tables not read on intervals (every table row's column 13 zero)."""
    stage._interval_rows = lambda d, hw: stage._TM
    try:
        return stage.interval_classify(Q, D, h)
    finally:
        del stage._interval_rows


def test_the_kernel_reads_a_table_on_an_interval_as_interval_tables_does(ur5):
    """The compiled interval tests leave a robot-robot pair open exactly where its padded spheres touch and
    ``interval_tables`` (the NumPy rule: the cells of the interval's two ends and their mixed corners) does not prove
    it apart: the pairs left open with the tables read are those left open without them, minus the ones the tables
    prove, on near-contact intervals of every width, narrower and wider than the tables' cells."""
    robot, checker, exact = ur5
    stage = checker.stage
    rng = np.random.default_rng(5)
    Q = robot.random_configurations(rng, 4000)
    touch = flags_numpy(stage, Q).astype(bool)  # (configurations whose spheres touch somewhere: near contacts)
    Q = Q[touch][:600]
    widths = np.array([w for t in stage.tables for w in t.width])
    compared = proved = 0
    for h in (0.25, 0.5, 1.0, 2.0):  # half-widths (fractions of D) around the tables' cell widths
        D = rng.normal(size=robot.nq) * (float(widths.min()) * 0.5)
        out, amb, namb = stage.interval_classify(Q, D, h)
        out0, amb0, namb0 = _without_interval_tables(stage, Q, D, h)
        tabled = stage.interval_tables(Q, D, h)
        for k in range(Q.shape[0]):
            if out0[k] != 1 or out[k] == 2:
                assert out[k] == out0[k] or (out0[k] == 1 and out[k] == 0), k
                continue
            want = {p for p in amb0[k, :namb0[k]].tolist() if not (p in tabled and tabled[p][k])}
            got = set(amb[k, :namb[k]].tolist())
            assert got == want, (h, k)
            assert (out[k] == 0) == (not want), (h, k)
            compared += 1
            proved += len(want) < namb0[k]
        assert (stage.interval_flags(Q, D, h) != 0).tolist() == (out != 0).tolist()
    assert compared > 500 and proved > 100, (compared, proved)
