"""Disabled collision pairs by sampling (the MoveIt setup assistant's method) and the SRDF that records them.

A link pair is disabled when it is **Adjacent** (parent and child in the kinematic tree; links without collision
geometry, e.g. ``tool0``, are skipped so ``link_6_t``/``camera_link`` count as adjacent), **Always** in collision
(in ≥ 99 % of the samples) or **Never** in collision across ≥ 10 000 uniform samples within the joint limits.
Because a pair that collides rarely can show no hit in 10 000 samples, every "never" candidate is also attacked
by a seeded local search that minimises its distance from the closest samples; a pair that the search drives
into contact stays enabled. Everything is drawn from one seeded ``numpy.random.Generator``, so the same seed
gives the same list; the seed and each pair's collision count are written into the SRDF as comments.
"""

from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from servoplan.contract.errors import InvalidRequest, InvalidRobot
from servoplan.robot.model import RobotModel, build_robot, hp20d_paths

#: the seed of the committed ``hp20d.srdf``
HP20D_SEED = 20240611
#: samples of the committed ``hp20d.srdf`` (the MoveIt setup assistant's default density)
HP20D_SAMPLES = 10_000
#: seed of the SRDFs generated for user URDFs (``servoplan srdf FILE.urdf``, a robot given without an SRDF)
AUTO_SEED = 0


@dataclass(frozen=True)
class SrdfOptions:
    """Sampling parameters.

    Parameters
    ----------
    samples : int
        Uniform configurations within the joint limits (≥ 100; the MoveIt method uses 10 000).
    seed : int
        Seed of the ``numpy.random.Generator`` (≥ 0).
    always_fraction : float
        A pair colliding in at least this fraction of the samples is disabled as "Always" (0.5..1).
    search_starts : int
        Local-search starts per "never" candidate (the closest samples; 0 disables the search).
    search_iterations : int
        Perturbations per start (0..100 000).
    """

    samples: int = HP20D_SAMPLES
    seed: int = HP20D_SEED
    always_fraction: float = 0.99
    search_starts: int = 16
    search_iterations: int = 400

    def __post_init__(self) -> None:
        if not isinstance(self.samples, int) or self.samples < 100:
            raise InvalidRequest("must be an integer ≥ 100", field="samples")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise InvalidRequest("must be a non-negative integer", field="seed")
        if not 0.5 <= float(self.always_fraction) <= 1.0:
            raise InvalidRequest("must be in [0.5, 1]", field="always_fraction")
        if not isinstance(self.search_starts, int) or not 0 <= self.search_starts <= 1000:
            raise InvalidRequest("must be an integer in [0, 1000]", field="search_starts")
        if not isinstance(self.search_iterations, int) or not 0 <= self.search_iterations <= 100_000:
            raise InvalidRequest("must be an integer in [0, 100000]", field="search_iterations")


#: the options of an SRDF generated on first use of a URDF given without one (a few seconds for a 7-joint arm
#: with primitive geometry): fewer samples than the HP20D's, each "never" pair still attacked by the local search
AUTO_OPTIONS = SrdfOptions(samples=4000, seed=AUTO_SEED, search_starts=8, search_iterations=300)


@dataclass
class PairStat:
    """Sampling statistics of one link pair; ``reason`` is ``Adjacent``/``Always``/``Never`` or ``None`` (checked)."""

    link1: str
    link2: str
    collisions: int = 0
    samples: int = 0
    min_distance: float = float("inf")
    search_distance: float | None = None
    reason: str | None = None

    @property
    def fraction(self) -> float:
        """Fraction of the samples in which the pair collided."""
        return self.collisions / self.samples if self.samples else 0.0


@dataclass
class SrdfReport:
    """Every link pair of the robot with its statistics and verdict."""

    robot: str
    options: SrdfOptions
    pairs: list[PairStat] = field(default_factory=list)

    @property
    def disabled(self) -> list[tuple[str, str, str]]:
        """``(link1, link2, reason)`` of the disabled pairs, in a stable order."""
        return [(p.link1, p.link2, p.reason) for p in self.pairs if p.reason is not None]

    @property
    def enabled(self) -> list[PairStat]:
        """Pairs the checker keeps testing."""
        return [p for p in self.pairs if p.reason is None]


def _urdf_tree(urdf: Path) -> tuple[dict[str, str], str]:
    """child link -> parent link of every URDF joint, and the root link."""
    try:
        root = ET.parse(urdf).getroot()
    except (ET.ParseError, OSError) as exc:
        raise InvalidRobot(f"malformed URDF {urdf}: {exc}", field="robot.urdf") from None
    parent: dict[str, str] = {}
    for j in root.iter("joint"):
        p, c = j.find("parent"), j.find("child")
        if p is not None and c is not None:
            parent[c.get("link", "")] = p.get("link", "")
    links = [e.get("name", "") for e in root.iter("link")]
    roots = [n for n in links if n not in parent]
    return parent, roots[0] if roots else (links[0] if links else "")


def adjacent_link_pairs(robot: RobotModel) -> list[tuple[str, str]]:
    """Parent/child pairs among the links with collision geometry (geometry-less links are skipped over)."""
    parent, _ = _urdf_tree(robot.urdf_path)
    with_geom = set(robot.link_names)
    out: list[tuple[str, str]] = []
    for link in robot.link_names:
        up = parent.get(link)
        while up is not None and up not in with_geom:
            up = parent.get(up)
        if up is not None:
            pair = (up, link)
            if pair not in out:
                out.append(pair)
    return out


def _link_pairs(robot: RobotModel) -> list[tuple[str, str]]:
    names = robot.link_names
    return [(a, b) for a, b in itertools.combinations(names, 2)]


def _key(a: str, b: str) -> tuple[str, str]:
    return (a, b) if a <= b else (b, a)


def _all_pairs_geometry(robot: RobotModel) -> tuple[pin.GeometryModel, list[tuple[str, str]]]:
    """Every geometry pair between different links (same-body pairs left out), and each pair's link names."""
    src = robot.collision_model
    gm = pin.GeometryModel()
    objs = list(src.geometryObjects)
    for g in objs:
        gm.addGeometryObject(g)
    links = [str(robot.model.frames[g.parentFrame].name) for g in objs]
    pair_links: list[tuple[str, str]] = []
    for i, j in itertools.combinations(range(len(objs)), 2):
        if links[i] == links[j]:
            continue
        gm.addCollisionPair(pin.CollisionPair(i, j))
        pair_links.append(_key(links[i], links[j]))
    return gm, pair_links


def _pair_distance_fn(robot: RobotModel, gm: pin.GeometryModel, pair_ids: list[int]):
    """A function q -> min distance over the given geometry pairs (m)."""
    model = robot.model
    data = model.createData()
    gd = gm.createData()
    ids = [int(k) for k in pair_ids]

    def dist(q: np.ndarray) -> float:
        pin.updateGeometryPlacements(model, data, gm, gd, q)
        return min((float(pin.computeDistance(gm, gd, k).min_distance) for k in ids), default=float("inf"))

    return dist


def generate_disabled_pairs(robot: RobotModel, options: SrdfOptions | None = None) -> SrdfReport:
    """Sample ``robot`` (loaded **without** an SRDF) and classify every link pair.

    Parameters
    ----------
    robot : RobotModel
        The arm; its own disabled pairs are ignored (all pairs between different links are sampled).
    options : SrdfOptions, optional
        Samples, seed, "always" threshold, local-search effort.

    Returns
    -------
    SrdfReport
        One ``PairStat`` per link pair, ``reason`` set for the disabled ones.
    """
    opts = options if options is not None else SrdfOptions()
    rng = np.random.default_rng(opts.seed)
    gm, pair_links = _all_pairs_geometry(robot)
    model = robot.model
    data = model.createData()
    gd = gm.createData()
    keys = sorted(set(pair_links))
    Q = robot.random_configurations(rng, opts.samples)
    n_pairs = len(pair_links)
    # per sample and geometry pair: in collision? distance? (then reduced to link pairs with numpy)
    hit = np.zeros((opts.samples, n_pairs), dtype=bool)
    dists = np.full((opts.samples, n_pairs), np.inf)
    if n_pairs:
        for s in range(opts.samples):
            pin.computeDistances(model, data, gm, gd, Q[s])
            pin.computeCollisions(gm, gd, False)
            dists[s] = [r.min_distance for r in gd.distanceResults]
            hit[s] = [r.isCollision() for r in gd.collisionResults]
    key_of = np.array([keys.index(pk) for pk in pair_links], dtype=int)
    col: dict[tuple[str, str], int] = {}
    dmin: dict[tuple[str, str], float] = {}
    closest: dict[tuple[str, str], list[int]] = {}
    for k, key in enumerate(keys):
        cols = np.nonzero(key_of == k)[0]
        link_d = dists[:, cols].min(axis=1)
        col[key] = int(hit[:, cols].any(axis=1).sum())
        dmin[key] = float(link_d.min())
        # the closest samples (ties: the earlier sample first)
        closest[key] = [int(i) for i in np.argsort(link_d, kind="stable")[: opts.search_starts]]
    adjacent = {_key(a, b) for a, b in adjacent_link_pairs(robot)}
    report = SrdfReport(robot=robot.name, options=opts)
    lower, upper = robot.lower, robot.upper
    span = upper - lower
    for key in [_key(a, b) for a, b in _link_pairs(robot)]:
        stat = PairStat(key[0], key[1], col.get(key, 0), opts.samples, dmin.get(key, float("inf")))
        if key in adjacent:
            stat.reason = "Adjacent"
        elif key not in col:
            stat.reason = "Adjacent"  # same body (e.g. links joined by fixed joints without geometry between)
        elif stat.collisions >= opts.always_fraction * opts.samples:
            stat.reason = "Always"
        elif stat.collisions == 0:
            # a "never" candidate: try to drive it into contact before trusting the sampling
            ids = [k for k, pk in enumerate(pair_links) if pk == key]
            dist = _pair_distance_fn(robot, gm, ids)
            best_all = float("inf")
            for s in closest[key]:
                q = Q[s].copy()
                best = dist(q)
                sigma = 0.15 * span
                for _ in range(opts.search_iterations):
                    cand = np.clip(q + rng.normal(0.0, 1.0, robot.nq) * sigma, lower, upper)
                    d = dist(cand)
                    if d < best:
                        q, best = cand, d
                    else:
                        sigma = np.maximum(sigma * 0.985, 1e-3)
                    if best <= 0.0:
                        break
                best_all = min(best_all, best)
                if best_all <= 0.0:
                    break
            stat.search_distance = best_all
            if best_all > 0.0:
                stat.reason = "Never"
        report.pairs.append(stat)
    return report


def srdf_xml(report: SrdfReport, robot_name: str, tip_link: str = "tool0", base_link: str = "base_link",
             source: str | None = None) -> str:
    """The SRDF text (MoveIt format) of a report, with the seed and per-pair counts as comments.

    ``source`` (a URDF path) is named in the header's "regenerate" line; without it, the HP20D's.
    """
    o = report.options
    # (an XML comment may not hold "--": the command line is spelt out)
    regen = (f"servoplan srdf {source.replace('--', '- -')} with seed {o.seed} and {o.samples} samples" if source
             else "python -m servoplan.robot.srdf > robot/models/hp20d.srdf")
    lines = [
        '<?xml version="1.0"?>',
        f"<!-- Generated by servoplan.robot.srdf (MoveIt setup-assistant method): {o.samples} uniform samples",
        f"     within the joint limits, seed={o.seed}, always >= {o.always_fraction:g}, never = 0 hits and a local",
        f"     search ({o.search_starts} starts x {o.search_iterations} steps) that found no contact.",
        f"     Regenerate: {regen} -->",
        f'<robot name="{robot_name}">',
        '  <group name="manipulator">',
        f'    <chain base_link="{base_link}" tip_link="{tip_link}"/>',
        "  </group>",
    ]
    for p in report.pairs:
        if p.reason is None:
            continue
        note = f"collided in {p.collisions}/{p.samples} samples"
        if p.reason == "Never":
            note += f"; min distance {p.min_distance:.3f} m sampled, {p.search_distance:.3f} m searched"
        lines.append(f'  <disable_collisions link1="{p.link1}" link2="{p.link2}" reason="{p.reason}"/>'
                     f"  <!-- {note} -->")
    lines.append("  <!-- pairs kept enabled (checked): -->")
    for p in report.enabled:
        extra = ""
        if p.collisions == 0 and p.search_distance is not None:
            extra = f", local search reached contact ({p.search_distance:.4f} m)"
        lines.append(f"  <!--   {p.link1} / {p.link2}: collided in {p.collisions}/{p.samples} samples"
                     f" ({100 * p.fraction:.2f} %){extra} -->")
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def hp20d_unfiltered() -> RobotModel:
    """The HP20D with every pair enabled (its URDF without the SRDF), for sampling."""
    urdf, _ = hp20d_paths()
    return build_robot("hp20d", urdf, None, [str(urdf.parent)], camera_frame="camera_optical")


def generate_hp20d_srdf(options: SrdfOptions | None = None) -> tuple[str, SrdfReport]:
    """The HP20D SRDF text and its report (defaults = the committed file's seed and sample count)."""
    report = generate_disabled_pairs(hp20d_unfiltered(), options)
    return srdf_xml(report, "motoman_hp20d"), report


def main() -> None:
    """Write the HP20D SRDF to stdout (``python -m servoplan.robot.srdf > robot/models/hp20d.srdf``)."""
    import sys

    text, _ = generate_hp20d_srdf()
    sys.stdout.write(text)


if __name__ == "__main__":
    main()
