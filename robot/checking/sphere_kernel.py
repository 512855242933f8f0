"""The sphere stage's compiled kernel (numba), vectorised across configurations.

Configurations are tested in blocks of ``LANES`` = 8 (VAMP's design). The block's joint values and joint frames are
stored structure-of-arrays (the last axis is the lane); each sphere test places its sphere and tests it for every
lane in one loop with no stores, which LLVM's SLP vectoriser packs into AVX2 instructions (four float64 lanes per
``ymm``), and returns the lanes that touch as a bit set. The hierarchy is descended for a block only where some
still-active lane's enclosing sphere touches: obstacles link sphere -> geometry sphere -> mid spheres -> fine spheres
(-> inner spheres when proving); robot-robot pairs, grouped by joint pair, joint sphere -> geometry spheres -> mid
spheres near the other geometry -> mid pairs -> fine spheres near the other mid -> fine pairs (-> inner spheres). A
lane stops at its first decided result (``prove = 0``: its first touching pair; ``prove = 1``: a proven collision),
the block when every lane has stopped.

Lessons that shaped it (numba 0.68, LLVM on AVX2): a lane loop with a compile-time trip count is fully unrolled
before the loop vectoriser runs, and the SLP vectoriser then packs it only if it stores nothing the loads may alias,
so the tests keep sphere centres in registers and return bit sets rather than writing masks or placed spheres
(placing spheres into arrays once per block and testing those was ~2x slower). The block width is a compile-time
constant of each specialisation (``lanes``, a tuple): 8 lanes for batches, 1 for a single configuration, whose
block would otherwise cost the work of eight. Forward kinematics (scalar per lane; ~0.17 µs per configuration)
stays a loop over the filled lanes only.

Every quantity is float64, so verdicts equal the NumPy reference's (``flags_numpy``) up to float rounding (~1e-16
relative, far inside the covers' padding) whatever block a configuration falls in.

The tables travel packed in one float and one int buffer (``pack_tables``): a numba call unboxes each argument, and
~40 separate arrays cost more per call than a configuration's work.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:  # the kernel's compiler; without it the NumPy reference runs (same verdicts, slower)
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a dependency
    numba = None
    HAVE_NUMBA = False

#: configurations per block (the SIMD width of the kernel's lane loops: two AVX2 float64 registers)
LANES = 8
#: the ``lanes`` argument of ``_nb_classify``: blocks of ``LANES`` (batches), or of one (a single configuration)
BLOCK = (0,) * LANES
SINGLE = (0,)

#: LLVM may reassociate and contract (FMA) the kernel's float arithmetic: the results move by ~1e-16 relative,
#: far inside the covers' padding; inputs are finite (the checker rejects NaN and Inf before the kernel)
FASTMATH = {"reassoc", "contract", "arcp", "nsz"}

#: the kernel's tables, packed into one float and one int buffer
F_TABLES = ("axis", "jrot", "jpos", "gcent", "grad", "fcent", "frad", "lcent", "lrad", "obst", "obst_inner", "icent",
            "irad", "mcent", "mrad", "scent", "srad")
I_TABLES = ("parent", "prismatic", "iq", "link_ids", "link_gstart", "link_gstop", "link_geoms", "pairmask",
            "kind", "istart", "istop", "ielig", "opair", "gmstart", "gmstop", "mfstart", "mfstop")
N_F = len(F_TABLES)
#: the header of the int buffer: sizes (joints J, geometries G, fine spheres S, obstacles O), then each table's range
N_SIZES = 4


def pack_tables(sizes: tuple[int, int, int, int], floats: dict[str, np.ndarray],
                ints: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(F, I)``: every table flattened into one float64 and one int64 buffer; ``I`` starts with the sizes and the
    [start, stop) of each table (floats in ``F``, ints in ``I``), in the order of ``F_TABLES`` and ``I_TABLES``."""
    head = N_SIZES + 2 * (len(F_TABLES) + len(I_TABLES))
    fparts, iparts, ranges = [], [], []
    f = 0
    for name in F_TABLES:
        a = np.ascontiguousarray(floats[name], dtype=np.float64).ravel()
        ranges += [f, f + a.size]
        f += a.size
        fparts.append(a)
    i = head
    for name in I_TABLES:
        a = np.ascontiguousarray(ints[name], dtype=np.int64).ravel()
        ranges += [i, i + a.size]
        i += a.size
        iparts.append(a)
    header = np.array([*sizes, *ranges], dtype=np.int64)
    F = np.concatenate(fparts) if fparts else np.zeros(0)
    return F, np.concatenate([header, *iparts])


#: columns of the kernel's robot-robot pair table (``self_pair_rows``)
PAIR_COLS = 10
#: columns of a free table's row in ``TM`` (``table_rows``): per axis (q index, lo, 1 / width, cells, periodic), then
#: the table's offset in ``TB``, then an interval call's (``interval_rows``) signed half-step along each axis and
#: whether it is used (1.0: the interval's box spans at most two cells on every axis)
TABLE_COLS = 14


def table_rows(tables: list[Any]) -> tuple[np.ndarray, np.ndarray]:
    """``(TM (max(T, 1), TABLE_COLS) float64, TB uint8)``: the kernel's free tables (``pair_tables.PairTable``: per
    axis q index, lower end, inverse cell width, cells, periodic; a 1-D table's second axis is q index -1 with one
    cell), their cells back to back in ``TB``."""
    TM = np.zeros((max(len(tables), 1), TABLE_COLS))
    parts, off = [], 0
    for t, tb in enumerate(tables):
        for k in range(2):
            if k < len(tb.q):
                TM[t, 5 * k:5 * k + 5] = (tb.q[k], tb.lo[k], 1.0 / tb.width[k], tb.n[k], float(tb.periodic[k]))
            else:
                TM[t, 5 * k:5 * k + 5] = (-1, 0.0, 0.0, 1, 0.0)
        TM[t, 10] = off
        flat = np.ascontiguousarray(tb.free, dtype=np.uint8).ravel()
        parts.append(flat)
        off += flat.size
    return TM, (np.concatenate(parts) if parts else np.zeros(1, dtype=np.uint8))


def interval_rows(TM: np.ndarray, n_tables: int, step: np.ndarray) -> np.ndarray:
    """A copy of the table rows ``TM`` (``table_rows``) for an interval call of the kernel: the intervals run from
    q - ``step`` to q + ``step`` (``step`` (nq,): the half-width times the segment's direction). A table is used
    where the interval spans at most two cells on each of its axes (``2 |step| < width``): the straight motion then
    stays in the cells of its two ends and their mixed corners, the four cells the kernel reads
    (``_nb_table_box_bits``; ``SphereStage.interval_tables`` is the NumPy rule)."""
    out = TM.copy()
    if n_tables == 0:
        return out
    rows = out[:n_tables]
    q0, q1 = rows[:, 0].astype(np.int64), rows[:, 5].astype(np.int64)
    s0 = step[q0]
    s1 = np.where(q1 >= 0, step[np.maximum(q1, 0)], 0.0)
    ok = 2 * np.abs(s0) * rows[:, 2] < 1.0
    ok &= (q1 < 0) | (2 * np.abs(s1) * rows[:, 7] < 1.0)
    rows[:, 11], rows[:, 12], rows[:, 13] = s0, s1, ok
    return out


def obstacle_rows(rot: np.ndarray, pos: np.ndarray, param: np.ndarray) -> np.ndarray:
    """(max(O, 1), 16) one row per obstacle for the kernel: rotation (row-major), position, the 4 parameters."""
    O = rot.shape[0]
    out = np.zeros((max(O, 1), 16))
    out[:O, :9] = rot.reshape(O, 9)
    out[:O, 9:12] = pos
    out[:O, 12:] = param
    return out


def self_pair_rows(pairs: np.ndarray, pair_ids: np.ndarray, both_solid: np.ndarray, gjoint: np.ndarray,
                   rank: np.ndarray | None = None, table: np.ndarray | None = None) -> np.ndarray:
    """The kernel's robot-robot pair table: rows (geometry a, geometry b, pair id, both solid 0/1, joint a, joint b,
    first row of the joint pair's group, end of that group, offset of the group's paddings in ``P``: 0, the
    obstacles' set; ``SphereStage.interval_flags`` gives each group its own, index of the pair's free table in the
    kernel's table rows ``TM`` or -1: ``table`` (P,)), grouped by joint pair (the kernel tests
    the two joints' spheres once per group); with ``rank`` (P,), groups and the rows inside them by decreasing rank
    (how often the pair touches: a lane stops at its first touching pair)."""
    P = pairs.shape[0]
    ja, jb = gjoint[pairs[:, 0]], gjoint[pairs[:, 1]]
    rk = np.zeros(P) if rank is None else np.asarray(rank, dtype=float)
    group = ja * (int(gjoint.max(initial=0)) + 1) + jb
    grank = np.zeros(P)
    for gval in np.unique(group):
        grank[group == gval] = rk[group == gval].max()
    order = np.lexsort((-rk, jb, ja, -grank)) if P else np.zeros(0, dtype=np.int64)
    out = np.zeros((P, PAIR_COLS), dtype=np.int64)
    out[:, 9] = -1 if table is None else np.asarray(table, dtype=np.int64)[order]
    out[:, 0], out[:, 1] = pairs[order, 0], pairs[order, 1]
    out[:, 2], out[:, 3] = pair_ids[order], both_solid[order]
    out[:, 4], out[:, 5] = ja[order], jb[order]
    r = 0
    while r < P:
        e = r
        while e < P and out[e, 4] == out[r, 4] and out[e, 5] == out[r, 5]:
            e += 1
        out[r:e, 6], out[r:e, 7] = r, e
        r = e
    return out


def _njit(fn: Any) -> Any:
    return numba.njit(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy")(fn) if HAVE_NUMBA else fn


def _njit_inline(fn: Any) -> Any:
    """A small kernel helper, inlined into its caller at Numba IR level."""
    return numba.njit(cache=True, nogil=True, inline="always", fastmath=FASTMATH, error_model="numpy")(fn) \
        if HAVE_NUMBA else fn


@_njit_inline
def _fv(F, I, k):  # pragma: no cover - compiled
    return F[I[N_SIZES + 2 * k]:I[N_SIZES + 2 * k + 1]]


@_njit_inline
def _iv(I, k):  # pragma: no cover - compiled
    b = N_SIZES + 2 * (N_F + k)
    return I[I[b]:I[b + 1]]


@_njit
def _nb_sincos_lanes(L, V, S, C):  # pragma: no cover - compiled
    """S, C = sin V, cos V over the lanes, to ~1e-16 absolute for |v| < 1e6 (quadrant reduction, then Taylor series
    to degree 17 on |r| <= pi/4, remainder < 1e-16; the quadrant picked by selects, so the loop is SIMD); larger |v|
    use libm."""
    for la in range(L):
        x = V[la]
        k = math.floor(x * 0.6366197723675814 + 0.5)  # 2/pi
        # x - k pi/2 in two parts (Cody-Waite): pi/2 = P1 + P2 with P1 exact in 33 bits
        r = (x - k * 1.5707963267341256) - k * 6.077100506506192e-11
        r2 = r * r
        s = r * (1.0 + r2 * (-1.0 / 6 + r2 * (1.0 / 120 + r2 * (-1.0 / 5040 + r2 * (1.0 / 362880 + r2 * (
            -1.0 / 39916800 + r2 * (1.0 / 6227020800 + r2 * (-1.0 / 1307674368000 + r2 * (
                1.0 / 355687428096000)))))))))
        c = 1.0 + r2 * (-0.5 + r2 * (1.0 / 24 + r2 * (-1.0 / 720 + r2 * (1.0 / 40320 + r2 * (-1.0 / 3628800 + r2 * (
            1.0 / 479001600 + r2 * (-1.0 / 87178291200 + r2 * (1.0 / 20922789888000))))))))
        m = k - 4.0 * math.floor(k * 0.25)  # quadrant 0..3 (exact in float64)
        odd = (m == 1.0) | (m == 3.0)
        sv = c if odd else s
        cv = s if odd else c
        S[la] = -sv if m >= 2.0 else sv
        C[la] = -cv if (m == 1.0) | (m == 2.0) else cv
    for la in range(L):
        if not abs(V[la]) < 1e6:
            S[la] = math.sin(V[la])
            C[la] = math.cos(V[la])


@_njit
def _nb_fk_lanes(L, Qb, parent, prismatic, axis, jrot, jpos, iq, R, T, sn, cs):  # pragma: no cover - compiled
    """Joint frames of the block: Qb (nq, LANES) -> R (J, 9, LANES) row-major rotations, T (J, 3, LANES) origins
    (joint 0 = identity, set by the caller)."""
    nj = parent.shape[0]
    for j in range(1, nj):
        p = parent[j]
        r00, r01, r02 = jrot[j, 0, 0], jrot[j, 0, 1], jrot[j, 0, 2]
        r10, r11, r12 = jrot[j, 1, 0], jrot[j, 1, 1], jrot[j, 1, 2]
        r20, r21, r22 = jrot[j, 2, 0], jrot[j, 2, 1], jrot[j, 2, 2]
        px, py, pz = jpos[j, 0], jpos[j, 1], jpos[j, 2]
        ax, ay, az = axis[j, 0], axis[j, 1], axis[j, 2]
        Rp, Tp, Rj, Tj = R[p], T[p], R[j], T[j]
        v = Qb[iq[j]]
        if prismatic[j] == 1:
            for la in range(L):
                A00 = Rp[0, la] * r00 + Rp[1, la] * r10 + Rp[2, la] * r20
                A01 = Rp[0, la] * r01 + Rp[1, la] * r11 + Rp[2, la] * r21
                A02 = Rp[0, la] * r02 + Rp[1, la] * r12 + Rp[2, la] * r22
                A10 = Rp[3, la] * r00 + Rp[4, la] * r10 + Rp[5, la] * r20
                A11 = Rp[3, la] * r01 + Rp[4, la] * r11 + Rp[5, la] * r21
                A12 = Rp[3, la] * r02 + Rp[4, la] * r12 + Rp[5, la] * r22
                A20 = Rp[6, la] * r00 + Rp[7, la] * r10 + Rp[8, la] * r20
                A21 = Rp[6, la] * r01 + Rp[7, la] * r11 + Rp[8, la] * r21
                A22 = Rp[6, la] * r02 + Rp[7, la] * r12 + Rp[8, la] * r22
                Rj[0, la], Rj[1, la], Rj[2, la] = A00, A01, A02
                Rj[3, la], Rj[4, la], Rj[5, la] = A10, A11, A12
                Rj[6, la], Rj[7, la], Rj[8, la] = A20, A21, A22
                d = v[la]
                Tj[0, la] = Tp[0, la] + Rp[0, la] * px + Rp[1, la] * py + Rp[2, la] * pz \
                    + (A00 * ax + A01 * ay + A02 * az) * d
                Tj[1, la] = Tp[1, la] + Rp[3, la] * px + Rp[4, la] * py + Rp[5, la] * pz \
                    + (A10 * ax + A11 * ay + A12 * az) * d
                Tj[2, la] = Tp[2, la] + Rp[6, la] * px + Rp[7, la] * py + Rp[8, la] * pz \
                    + (A20 * ax + A21 * ay + A22 * az) * d
        else:
            _nb_sincos_lanes(L, v, sn, cs)
            for la in range(L):
                s, c = sn[la], cs[la]
                k = 1.0 - c
                # Rodrigues: Rq = c I + s [a]x + k a a^T, then Rj = Rp @ jrot @ Rq
                q00, q01, q02 = c + k * ax * ax, k * ax * ay - s * az, k * ax * az + s * ay
                q10, q11, q12 = k * ay * ax + s * az, c + k * ay * ay, k * ay * az - s * ax
                q20, q21, q22 = k * az * ax - s * ay, k * az * ay + s * ax, c + k * az * az
                A00 = Rp[0, la] * r00 + Rp[1, la] * r10 + Rp[2, la] * r20
                A01 = Rp[0, la] * r01 + Rp[1, la] * r11 + Rp[2, la] * r21
                A02 = Rp[0, la] * r02 + Rp[1, la] * r12 + Rp[2, la] * r22
                A10 = Rp[3, la] * r00 + Rp[4, la] * r10 + Rp[5, la] * r20
                A11 = Rp[3, la] * r01 + Rp[4, la] * r11 + Rp[5, la] * r21
                A12 = Rp[3, la] * r02 + Rp[4, la] * r12 + Rp[5, la] * r22
                A20 = Rp[6, la] * r00 + Rp[7, la] * r10 + Rp[8, la] * r20
                A21 = Rp[6, la] * r01 + Rp[7, la] * r11 + Rp[8, la] * r21
                A22 = Rp[6, la] * r02 + Rp[7, la] * r12 + Rp[8, la] * r22
                Rj[0, la] = A00 * q00 + A01 * q10 + A02 * q20
                Rj[1, la] = A00 * q01 + A01 * q11 + A02 * q21
                Rj[2, la] = A00 * q02 + A01 * q12 + A02 * q22
                Rj[3, la] = A10 * q00 + A11 * q10 + A12 * q20
                Rj[4, la] = A10 * q01 + A11 * q11 + A12 * q21
                Rj[5, la] = A10 * q02 + A11 * q12 + A12 * q22
                Rj[6, la] = A20 * q00 + A21 * q10 + A22 * q20
                Rj[7, la] = A20 * q01 + A21 * q11 + A22 * q21
                Rj[8, la] = A20 * q02 + A21 * q12 + A22 * q22
                Tj[0, la] = Tp[0, la] + Rp[0, la] * px + Rp[1, la] * py + Rp[2, la] * pz
                Tj[1, la] = Tp[1, la] + Rp[3, la] * px + Rp[4, la] * py + Rp[5, la] * pz
                Tj[2, la] = Tp[2, la] + Rp[6, la] * px + Rp[7, la] * py + Rp[8, la] * pz


@_njit
def _nb_obst_bits(lanes, k, ob, Rj, Tj, cx, cy, cz, r, mask):  # pragma: no cover - compiled
    """Bit l set (of ``mask``) where lane l's sphere centred at R_j c + T_j (c = (cx, cy, cz) in joint j's frame),
    radius r, meets the obstacle of kind k whose row ``ob`` is (rotation row-major 9, position 3, parameters 4), over
    ``len(lanes)`` lanes (``_nb_classify``'s ``lanes``). Placement and test in one lane loop with no stores (the SLP
    vectoriser packs it)."""
    L = len(lanes)
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = ob[0], ob[1], ob[2], ob[3], ob[4], ob[5], ob[6], ob[7], ob[8]
    tx, ty, tz, p0, p1, p2, p3 = ob[9], ob[10], ob[11], ob[12], ob[13], ob[14], ob[15]
    bits = 0
    if k == 4:  # half-space n . x <= offset
        for la in range(L):
            x = Rj[0, la] * cx + Rj[1, la] * cy + Rj[2, la] * cz + Tj[0, la]
            y = Rj[3, la] * cx + Rj[4, la] * cy + Rj[5, la] * cz + Tj[1, la]
            z = Rj[6, la] * cx + Rj[7, la] * cy + Rj[8, la] * cz + Tj[2, la]
            bits |= np.int64(x * p0 + y * p1 + z * p2 - p3 <= r) << la
        return bits & mask
    if k == 1:  # sphere
        rr = (r + p0) * (r + p0)
        for la in range(L):
            dx = Rj[0, la] * cx + Rj[1, la] * cy + Rj[2, la] * cz + Tj[0, la] - tx
            dy = Rj[3, la] * cx + Rj[4, la] * cy + Rj[5, la] * cz + Tj[1, la] - ty
            dz = Rj[6, la] * cx + Rj[7, la] * cy + Rj[8, la] * cz + Tj[2, la] - tz
            bits |= np.int64(dx * dx + dy * dy + dz * dz <= rr) << la
        return bits & mask
    r2 = r * r
    if k == 0:  # box
        for la in range(L):
            dx = Rj[0, la] * cx + Rj[1, la] * cy + Rj[2, la] * cz + Tj[0, la] - tx
            dy = Rj[3, la] * cx + Rj[4, la] * cy + Rj[5, la] * cz + Tj[1, la] - ty
            dz = Rj[6, la] * cx + Rj[7, la] * cy + Rj[8, la] * cz + Tj[2, la] - tz
            ex = max(abs(a00 * dx + a10 * dy + a20 * dz) - p0, 0.0)
            ey = max(abs(a01 * dx + a11 * dy + a21 * dz) - p1, 0.0)
            ez = max(abs(a02 * dx + a12 * dy + a22 * dz) - p2, 0.0)
            bits |= np.int64(ex * ex + ey * ey + ez * ez <= r2) << la
        return bits & mask
    if k == 2:  # cylinder
        for la in range(L):
            dx = Rj[0, la] * cx + Rj[1, la] * cy + Rj[2, la] * cz + Tj[0, la] - tx
            dy = Rj[3, la] * cx + Rj[4, la] * cy + Rj[5, la] * cz + Tj[1, la] - ty
            dz = Rj[6, la] * cx + Rj[7, la] * cy + Rj[8, la] * cz + Tj[2, la] - tz
            lx = a00 * dx + a10 * dy + a20 * dz
            ly = a01 * dx + a11 * dy + a21 * dz
            lz = a02 * dx + a12 * dy + a22 * dz
            a = max(math.sqrt(lx * lx + ly * ly) - p0, 0.0)
            b = max(abs(lz) - p1, 0.0)
            bits |= np.int64(a * a + b * b <= r2) << la
        return bits & mask
    rr = (r + p0) * (r + p0)  # capsule
    for la in range(L):
        dx = Rj[0, la] * cx + Rj[1, la] * cy + Rj[2, la] * cz + Tj[0, la] - tx
        dy = Rj[3, la] * cx + Rj[4, la] * cy + Rj[5, la] * cz + Tj[1, la] - ty
        dz = Rj[6, la] * cx + Rj[7, la] * cy + Rj[8, la] * cz + Tj[2, la] - tz
        lx = a00 * dx + a10 * dy + a20 * dz
        ly = a01 * dx + a11 * dy + a21 * dz
        lz = a02 * dx + a12 * dy + a22 * dz
        e = lz - min(max(lz, -p1), p1)
        bits |= np.int64(lx * lx + ly * ly + e * e <= rr) << la
    return bits & mask



#: the same test inlined at Numba IR level, for the hottest call (each link sphere against each obstacle); the other
#: levels call ``_nb_obst_bits`` (inlining all of them triples the first compile for a few percent)
_nb_obst_bits_il = numba.njit(cache=True, nogil=True, inline="always", fastmath=FASTMATH, error_model="numpy")(
    _nb_obst_bits.py_func) if HAVE_NUMBA else _nb_obst_bits

@_njit_inline
def _nb_near_bits(L, Ra, Ta, ax, ay, az, ra, Rb, Tb, bx, by, bz, rb, mask):  # pragma: no cover - compiled
    """Bit l set (of ``mask``) where lane l's spheres R_a a + T_a (radius ra) and R_b b + T_b (radius rb) meet."""
    rr = (ra + rb) * (ra + rb)
    bits = 0
    for la in range(L):
        dx = Ra[0, la] * ax + Ra[1, la] * ay + Ra[2, la] * az + Ta[0, la] \
            - (Rb[0, la] * bx + Rb[1, la] * by + Rb[2, la] * bz + Tb[0, la])
        dy = Ra[3, la] * ax + Ra[4, la] * ay + Ra[5, la] * az + Ta[1, la] \
            - (Rb[3, la] * bx + Rb[4, la] * by + Rb[5, la] * bz + Tb[1, la])
        dz = Ra[6, la] * ax + Ra[7, la] * ay + Ra[8, la] * az + Ta[2, la] \
            - (Rb[6, la] * bx + Rb[7, la] * by + Rb[8, la] * bz + Tb[2, la])
        bits |= np.int64(dx * dx + dy * dy + dz * dz <= rr) << la
    return bits & mask


@_njit_inline
def _nb_table_cell(x, lo, iw, n, per):  # pragma: no cover - compiled
    """The cell of coordinate ``x`` on a table axis (wrapped when periodic, clipped to the table)."""
    y = (x - lo) * iw
    if per != 0.0:
        y = y - n * math.floor(y / n)
    return min(max(int(math.floor(y)), 0), int(n) - 1)


@_njit_inline
def _nb_table_bits(L, Qb, TM, TB, t, mask):  # pragma: no cover - compiled
    """Bit l set (of ``mask``) where lane l's configuration falls in a cell of free table ``t`` proven free."""
    bits = 0
    q0, lo0, iw0, n0, per0 = int(TM[t, 0]), TM[t, 1], TM[t, 2], TM[t, 3], TM[t, 4]
    q1, lo1, iw1, n1, per1 = int(TM[t, 5]), TM[t, 6], TM[t, 7], TM[t, 8], TM[t, 9]
    off = int(TM[t, 10])
    m1 = int(n1)
    for la in range(L):
        if (mask >> la) & 1:
            i0 = _nb_table_cell(Qb[q0, la], lo0, iw0, n0, per0)
            i1 = 0
            if q1 >= 0:
                i1 = _nb_table_cell(Qb[q1, la], lo1, iw1, n1, per1)
            if TB[off + i0 * m1 + i1] != 0:
                bits |= np.int64(1) << la
    return bits


@_njit_inline
def _nb_table_box_bits(L, Qb, TM, TB, t, mask):  # pragma: no cover - compiled
    """Bit l set (of ``mask``) where the interval of lane l (from q - step to q + step, ``interval_rows``' columns
    11 and 12) stays in cells of free table ``t`` proven free: the cells of its two ends and their mixed corners."""
    bits = 0
    q0, lo0, iw0, n0, per0 = int(TM[t, 0]), TM[t, 1], TM[t, 2], TM[t, 3], TM[t, 4]
    q1, lo1, iw1, n1, per1 = int(TM[t, 5]), TM[t, 6], TM[t, 7], TM[t, 8], TM[t, 9]
    off, s0, s1 = int(TM[t, 10]), TM[t, 11], TM[t, 12]
    m1 = int(n1)
    for la in range(L):
        if (mask >> la) & 1:
            a0 = _nb_table_cell(Qb[q0, la] - s0, lo0, iw0, n0, per0)
            b0 = _nb_table_cell(Qb[q0, la] + s0, lo0, iw0, n0, per0)
            a1, b1 = 0, 0
            if q1 >= 0:
                a1 = _nb_table_cell(Qb[q1, la] - s1, lo1, iw1, n1, per1)
                b1 = _nb_table_cell(Qb[q1, la] + s1, lo1, iw1, n1, per1)
            if TB[off + a0 * m1 + a1] != 0 and TB[off + b0 * m1 + b1] != 0 and TB[off + a0 * m1 + b1] != 0 \
                    and TB[off + b0 * m1 + a1] != 0:
                bits |= np.int64(1) << la
    return bits


@_njit
def _nb_classify(Q, order, start, first, F, I, P, self_pairs, always, prove, out, amb, namb,
                 lanes, TM, TB):  # pragma: no cover
    """Test rows ``order[start:]`` of Q (n, nq) against the packed tables ``F``, ``I`` (``pack_tables``), in blocks
    of ``len(lanes)`` consecutive positions of ``order`` (``lanes``: a tuple, so that the block width is a
    compile-time constant of each specialisation: ``BLOCK`` for batches, ``SINGLE`` for one configuration); lane
    masks are bit sets.

    ``P`` = paddings of the fine, geometry, link and mid spheres (S + G + J + M) or empty; a robot-robot pair reads
    them from its row's offset on (several sets back to back). ``self_pairs`` (P', PAIR_COLS): ``self_pair_rows``.
    ``always`` (A,): pair ids never tested by spheres. ``TM``, ``TB``: the free tables (``table_rows``) a pair row
    names in its column 9; a lane in a free cell skips that pair; with paddings (an interval call), only a table
    row that ``interval_rows`` marks used, and a lane whose interval stays in free cells.

    ``prove = 0``: ``out[row]`` = 1 when some pair's spheres touch, else 0.
    ``prove = 1``: ``out[row]`` = 2 when inner spheres prove a collision, 1 when some pair is undecided (its ids in
    ``amb[k - start, :namb[k - start]]``, k = position in ``order``, ``always`` included), 0 when every pair is apart.

    With ``first``, stop at the first position whose ``out`` is not 0 and return it (``len(order)`` if none); rows
    after it are not written."""
    nj, G, S, O = I[0], I[1], I[2], I[3]
    L = len(lanes)  # a compile-time constant: one specialisation per block width
    nq = Q.shape[1]
    axis = _fv(F, I, 0).reshape((nj, 3))
    jrot = _fv(F, I, 1).reshape((nj, 3, 3))
    jpos = _fv(F, I, 2).reshape((nj, 3))
    gcent = _fv(F, I, 3).reshape((G, 3))
    grad = _fv(F, I, 4)
    fcent = _fv(F, I, 5).reshape((S, 3))
    frad = _fv(F, I, 6)
    lcent = _fv(F, I, 7).reshape((nj, 3))
    lrad = _fv(F, I, 8)
    ob = _fv(F, I, 9).reshape((max(O, 1), 16))
    obi = _fv(F, I, 10).reshape((max(O, 1), 16))
    ni = _fv(F, I, 12).shape[0]
    icent = _fv(F, I, 11).reshape((ni, 3))
    irad = _fv(F, I, 12)
    mrad = _fv(F, I, 14)
    nm = mrad.shape[0]
    mcent = _fv(F, I, 13).reshape((nm, 3))
    scent = _fv(F, I, 15).reshape((nj, 3))
    srad = _fv(F, I, 16)
    parent = _iv(I, 0)
    prismatic = _iv(I, 1)
    iq = _iv(I, 2)
    link_ids = _iv(I, 3)
    link_gstart = _iv(I, 4)
    link_gstop = _iv(I, 5)
    link_geoms = _iv(I, 6)
    Ocols = max(O, 1)
    pairmask = _iv(I, 7).reshape((G, Ocols))
    kind = _iv(I, 8)
    istart = _iv(I, 9)
    istop = _iv(I, 10)
    ielig = _iv(I, 11).reshape((G, Ocols))
    opair = _iv(I, 12).reshape((G, Ocols))
    gmstart = _iv(I, 13)
    gmstop = _iv(I, 14)
    mfstart = _iv(I, 15)
    mfstop = _iv(I, 16)
    padded = P.shape[0] > 0
    n_order = order.shape[0]
    R = np.zeros((nj, 9, L))  # the block's joint frames (structure of arrays, lanes last)
    T = np.zeros((nj, 3, L))
    for la in range(L):
        R[0, 0, la] = R[0, 4, la] = R[0, 8, la] = 1.0
    Qb = np.empty((nq, L))
    sn = np.empty(L)
    cs = np.empty(L)
    mka = np.zeros(nm, dtype=np.int64)  # per mid: lanes near the other geometry's coarse sphere
    cand_a = np.empty(nm, dtype=np.int64)
    cand_b = np.empty(nm, dtype=np.int64)
    nfmax = 1  # most fine spheres under one mid
    for mm in range(nm):
        nfmax = max(nfmax, mfstop[mm] - mfstart[mm])
    fka = np.empty(nfmax, dtype=np.int64)  # fine spheres of a mid near the other mid, and their lanes
    fkm = np.empty(nfmax, dtype=np.int64)
    fkb = np.empty(nfmax, dtype=np.int64)
    fkn = np.empty(nfmax, dtype=np.int64)
    f = np.zeros(L, dtype=np.int64)  # 0 apart, 1 undecided, 2 proven colliding
    na = np.zeros(L, dtype=np.int64)
    for k0 in range(start, n_order, L):
        nl = min(L, n_order - k0)
        for la in range(L):
            i = order[k0 + la] if la < nl else order[k0]
            for d in range(nq):
                Qb[d, la] = Q[i, d]
            f[la] = 0
            na[la] = 0
        _nb_fk_lanes(nl, Qb, parent, prismatic, axis, jrot, jpos, iq, R, T, sn, cs)  # lanes past nl: masked out
        act = (1 << nl) - 1
        # obstacles: link sphere -> geometry sphere -> mid spheres -> fine spheres (-> inner spheres when proving)
        for li in range(link_ids.shape[0]):
            if act == 0:
                break
            j = link_ids[li]
            Rj, Tj = R[j], T[j]
            lr = lrad[j] + (P[S + G + j] if padded else 0.0)
            lx, ly, lz = lcent[j, 0], lcent[j, 1], lcent[j, 2]
            for o in range(O):
                if act == 0:
                    break
                ko = kind[o]
                m1 = _nb_obst_bits_il(lanes, ko, ob[o], Rj, Tj, lx, ly, lz, lr, act)
                if m1 == 0:
                    continue
                for m in range(link_gstart[li], link_gstop[li]):
                    g = link_geoms[m]
                    m1 &= act
                    if pairmask[g, o] == 0 or m1 == 0:
                        continue
                    gr = grad[g] + (P[S + g] if padded else 0.0)
                    m2 = _nb_obst_bits(lanes, ko, ob[o], Rj, Tj, gcent[g, 0], gcent[g, 1], gcent[g, 2], gr, m1)
                    if m2 == 0:
                        continue
                    tch = 0
                    for mm in range(gmstart[g], gmstop[g]):
                        m3 = m2 & ~tch
                        if m3 == 0:
                            break
                        rm = mrad[mm] + (P[S + G + nj + mm] if padded else 0.0)
                        m3 = _nb_obst_bits(lanes, ko, ob[o], Rj, Tj, mcent[mm, 0], mcent[mm, 1], mcent[mm, 2], rm, m3)
                        if m3 == 0:
                            continue
                        for s in range(mfstart[mm], mfstop[mm]):
                            h = _nb_obst_bits(lanes, ko, ob[o], Rj, Tj, fcent[s, 0], fcent[s, 1], fcent[s, 2],
                                              frad[s] + (P[s] if padded else 0.0), m3)
                            tch |= h
                            m3 &= ~h
                            if m3 == 0:
                                break
                    if tch == 0:
                        continue
                    if prove == 0:
                        for la in range(L):
                            if (tch >> la) & 1:
                                f[la] = 1
                        act &= ~tch
                        continue
                    prv = 0
                    if ielig[g, o] == 1:
                        m3 = tch
                        for s in range(istart[g], istop[g]):
                            h = _nb_obst_bits(lanes, ko, obi[o], Rj, Tj, icent[s, 0], icent[s, 1], icent[s, 2],
                                              irad[s], m3)
                            prv |= h
                            m3 &= ~h
                            if m3 == 0:
                                break
                    pid = opair[g, o]
                    for la in range(L):
                        if (tch >> la) & 1:
                            if (prv >> la) & 1:
                                f[la] = 2
                            else:
                                f[la] = 1
                                amb[k0 + la - start, na[la]] = pid
                                na[la] += 1
                    act &= ~prv
        # robot-robot pairs, grouped by joint pair: joint spheres, then per geometry pair the coarse spheres, the mids
        # of each near the other's coarse sphere, mid pairs, fine pairs (-> inner spheres when proving)
        p = 0
        npairs = self_pairs.shape[0]
        while p < npairs and act != 0:
            ja, jb, gend = self_pairs[p, 4], self_pairs[p, 5], self_pairs[p, 7]
            po = self_pairs[p, 8]  # where the group's paddings start in P
            Ra, Ta, Rb, Tb = R[ja], T[ja], R[jb], T[jb]
            m1 = _nb_near_bits(L, Ra, Ta, scent[ja, 0], scent[ja, 1], scent[ja, 2],
                               srad[ja] + (P[po + S + G + ja] if padded else 0.0),
                               Rb, Tb, scent[jb, 0], scent[jb, 1], scent[jb, 2],
                               srad[jb] + (P[po + S + G + jb] if padded else 0.0), act)
            if m1 == 0:
                p = gend
                continue
            for pp in range(p, gend):
                m1 &= act
                if m1 == 0:
                    break
                mp = m1
                tix = self_pairs[pp, 9]
                if tix >= 0:
                    if not padded:
                        mp &= ~_nb_table_bits(L, Qb, TM, TB, tix, mp)
                    elif TM[tix, 13] != 0.0:
                        mp &= ~_nb_table_box_bits(L, Qb, TM, TB, tix, mp)
                    if mp == 0:
                        continue
                a, b = self_pairs[pp, 0], self_pairs[pp, 1]
                ra = grad[a] + (P[po + S + a] if padded else 0.0)
                rb = grad[b] + (P[po + S + b] if padded else 0.0)
                gax, gay, gaz = gcent[a, 0], gcent[a, 1], gcent[a, 2]
                gbx, gby, gbz = gcent[b, 0], gcent[b, 1], gcent[b, 2]
                m2 = _nb_near_bits(L, Ra, Ta, gax, gay, gaz, ra, Rb, Tb, gbx, gby, gbz, rb, mp)
                if m2 == 0:
                    continue
                nb = 0  # b's mids near a's coarse sphere
                for u in range(gmstart[b], gmstop[b]):
                    h = _nb_near_bits(L, Rb, Tb, mcent[u, 0], mcent[u, 1], mcent[u, 2],
                                      mrad[u] + (P[po + S + G + nj + u] if padded else 0.0),
                                      Ra, Ta, gax, gay, gaz, ra, m2)
                    if h:
                        mka[u] = h
                        cand_b[nb] = u
                        nb += 1
                if nb == 0:
                    continue
                nab = 0  # a's mids near b's coarse sphere
                for u in range(gmstart[a], gmstop[a]):
                    h = _nb_near_bits(L, Ra, Ta, mcent[u, 0], mcent[u, 1], mcent[u, 2],
                                      mrad[u] + (P[po + S + G + nj + u] if padded else 0.0),
                                      Rb, Tb, gbx, gby, gbz, rb, m2)
                    if h:
                        mka[u] = h
                        cand_a[nab] = u
                        nab += 1
                tch = 0
                for x in range(nab):
                    ma = cand_a[x]
                    rma = mrad[ma] + (P[po + S + G + nj + ma] if padded else 0.0)
                    for y in range(nb):
                        mb = cand_b[y]
                        m3 = mka[ma] & mka[mb] & ~tch
                        if m3 == 0:
                            continue
                        rmb = mrad[mb] + (P[po + S + G + nj + mb] if padded else 0.0)
                        m3 = _nb_near_bits(L, Ra, Ta, mcent[ma, 0], mcent[ma, 1], mcent[ma, 2], rma,
                                           Rb, Tb, mcent[mb, 0], mcent[mb, 1], mcent[mb, 2], rmb, m3)
                        if m3 == 0:
                            continue
                        # a's fine spheres near b's mid, b's near a's mid, then the pairs of those
                        nfa = 0
                        for s in range(mfstart[ma], mfstop[ma]):
                            h = _nb_near_bits(L, Ra, Ta, fcent[s, 0], fcent[s, 1], fcent[s, 2],
                                              frad[s] + (P[po + s] if padded else 0.0), Rb, Tb, mcent[mb, 0],
                                              mcent[mb, 1], mcent[mb, 2], rmb, m3)
                            if h:
                                fka[nfa] = s
                                fkm[nfa] = h
                                nfa += 1
                        if nfa == 0:
                            continue
                        nfb = 0
                        for u in range(mfstart[mb], mfstop[mb]):
                            h = _nb_near_bits(L, Rb, Tb, fcent[u, 0], fcent[u, 1], fcent[u, 2],
                                              frad[u] + (P[po + u] if padded else 0.0), Ra, Ta, mcent[ma, 0],
                                              mcent[ma, 1], mcent[ma, 2], rma, m3)
                            if h:
                                fkb[nfb] = u
                                fkn[nfb] = h
                                nfb += 1
                        for xs in range(nfa):
                            s = fka[xs]
                            rs = frad[s] + (P[po + s] if padded else 0.0)
                            for yu in range(nfb):
                                mm4 = fkm[xs] & fkn[yu] & m3
                                if mm4 == 0:
                                    continue
                                u = fkb[yu]
                                h = _nb_near_bits(L, Ra, Ta, fcent[s, 0], fcent[s, 1], fcent[s, 2], rs,
                                                  Rb, Tb, fcent[u, 0], fcent[u, 1], fcent[u, 2],
                                                  frad[u] + (P[po + u] if padded else 0.0), mm4)
                                tch |= h
                                m3 &= ~h
                                if m3 == 0:
                                    break
                            if m3 == 0:
                                break
                if tch == 0:
                    continue
                if prove == 0:
                    for la in range(L):
                        if (tch >> la) & 1:
                            f[la] = 1
                    act &= ~tch
                    continue
                prv = 0
                if self_pairs[pp, 3] == 1:
                    m3 = tch
                    for s in range(istart[a], istop[a]):
                        for u in range(istart[b], istop[b]):
                            h = _nb_near_bits(L, Ra, Ta, icent[s, 0], icent[s, 1], icent[s, 2], irad[s],
                                              Rb, Tb, icent[u, 0], icent[u, 1], icent[u, 2], irad[u], m3)
                            prv |= h
                            m3 &= ~h
                            if m3 == 0:
                                break
                        if m3 == 0:
                            break
                pid = self_pairs[pp, 2]
                for la in range(L):
                    if (tch >> la) & 1:
                        if (prv >> la) & 1:
                            f[la] = 2
                        else:
                            f[la] = 1
                            amb[k0 + la - start, na[la]] = pid
                            na[la] += 1
                act &= ~prv
            p = gend
        for la in range(nl):
            k = k0 + la
            if prove == 1:
                if f[la] != 2 and always.shape[0] > 0:
                    for m in range(always.shape[0]):
                        amb[k - start, na[la]] = always[m]
                        na[la] += 1
                    f[la] = 1
                namb[k - start] = na[la] if f[la] == 1 else 0
            out[order[k]] = f[la]
            if first and f[la] != 0:
                return k
    return n_order
