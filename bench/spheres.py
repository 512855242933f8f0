"""``servoplan bench spheres``: the compiled sphere stage in front of the exact checker, against the exact checker.

Cases: the HP20D in the paper workspace, and the MotionBenchMaker UR5 and Panda (their mesh robots, one problem per
scenario; skipped with a message when the MBM data is not there). Per case, configurations as the MBM checker bench
draws them (start, goal, 40 % uniform, 45 % near the goal, 15 % near the start) plus near-contact ones (bisection
from a free to a colliding configuration, to 1e-6 rad). Reported per case, measured in the same process, interleaved
(each repetition times every variant once; the median repetition is kept), in CPU µs per configuration amortised
over batches of ``--batch``:

* ``exact``: ``CollisionChecker.is_valid_batch`` (today's checker, coal through Pinocchio's broad phase);
* ``spheres``: ``SphereCollisionChecker.is_valid_batch`` (kernel, then coal on the pairs the spheres leave undecided,
  alone);
* ``kernel``: the sphere kernel alone (``SphereStage.flags``);
* the fraction of configurations the spheres settle (cleared, or proven colliding by inner spheres), coal's cost per
  configuration it settles (the undecided pairs alone), the robot-robot pairs tested with tight covers, the
  disagreements with the exact checker, and the configurations the spheres of every pair call free that coal calls
  colliding (both must be 0).

Also the first-call cost of the kernel: a fresh process with numba's on-disk cache (the normal case) and with an
empty cache (the one-time compile), the time to fit each robot's cover in the bench's process, and a robot's first
sphere checker in a fresh process on an empty cover cache and then on that cache (``first_build_costs``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.bench.common import figure, markdown_table, save_figure, write_csv
from servoplan.bench.report import first_table, write_report

HELP = "sphere stage vs exact checker: µs per configuration in batches, fraction settled by spheres, disagreements"
EPILOG = """examples:
  servoplan bench spheres --quick        2 000 configurations per robot, 3 repetitions
  servoplan bench spheres                20 000 configurations per robot, 5 repetitions
  servoplan bench spheres --mbm-dir /data/mbm --robots ur5,panda

writes spheres.csv, spheres.png and spheres.md under --out; prints a JSON summary on stdout.
"""

#: the issue's targets: amortised µs per configuration, and the speed-up over the exact checker
TARGET_US = 0.5
TARGET_RATIO = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--configs``, ``--near``, ``--batch``, ``--reps``, ``--seed``, ``--robots``, ``--mbm-dir``, ``--scenarios``."""
    parser.add_argument("--configs", type=int, default=None,
                        help="configurations per robot (default 20000; quick 2000), split over its scenes")
    parser.add_argument("--near", type=float, default=0.1, help="share of near-contact configurations (default 0.1)")
    parser.add_argument("--batch", type=int, default=256, help="batch size of the timed calls (default 256)")
    parser.add_argument("--reps", type=int, default=None, help="interleaved repetitions (default 5; quick 3)")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed")
    parser.add_argument("--robots", default="hp20d,ur5,panda", help="comma-separated: hp20d, ur5, panda (MBM)")
    parser.add_argument("--mbm-dir", default=None,
                        help="MBM problems (default: bench/data/mbm in the source tree, else the mbm bench's default)")
    parser.add_argument("--scenarios", default=None, help="MBM scenarios (default: all seven; quick: 3)")
    parser.add_argument("--no-first-call", action="store_true", help="skip the fresh-process first-call timings")


def _say(text: str) -> None:
    sys.stderr.write(text + "\n")


def mbm_dir(arg: str | None) -> Path | None:
    """The MBM folder: ``arg``, else ``bench/data/mbm`` next to this module, else ``servoplan bench mbm``'s default;
    ``None`` when none exists."""
    cands = [Path(arg)] if arg else []
    cands.append(Path(__file__).resolve().parent / "data" / "mbm")
    if not arg:
        from servoplan.bench.mbm import default_mbm_dir

        cands.append(default_mbm_dir())
    for c in cands:
        if (c / "index.json").is_file():
            return c
    return None


def cases(robots: list[str], mbm: Path | None, scenarios: list[str], seed: int) -> list[dict[str, Any]]:
    """(robot label, scene label, robot model, scene, problem data or None) for every case to run."""
    from servoplan.robot.model import load_robot
    from servoplan.robot.scene import Scene, paper_workspace

    out: list[dict[str, Any]] = []
    for rb in robots:
        if rb == "hp20d":
            out.append({"robot": "hp20d", "scene": "paper", "model": load_robot("hp20d"), "world": paper_workspace(),
                        "data": None})
            continue
        if mbm is None:
            _say(f"bench spheres: no MBM data (bench/data/mbm or --mbm-dir): skipping {rb}")
            continue
        from servoplan.bench.mbm import load_problem, problem_ids

        for sc in scenarios:
            pid = problem_ids(mbm, rb, sc, 1, seed)[0]
            data, base = load_problem(mbm, rb, sc, pid)
            out.append({"robot": f"mbm-{rb}", "scene": sc, "model": load_robot(data["robot"], base),
                        "world": Scene.from_json(data["scene"]), "data": data, "mbm": str(mbm), "pid": pid})
    return out


def near_contact(checker: Any, rng: np.random.Generator, n: int, lower: np.ndarray, upper: np.ndarray,
                 batch: int = 128) -> np.ndarray:
    """``n`` configurations within ~1e-6 rad of contact (both ends of free-to-colliding bisections), from at most
    200 batches of ``batch`` uniform samples."""
    out: list[np.ndarray] = []
    for _ in range(200):
        if len(out) >= n:
            break
        Q = rng.uniform(lower, upper, size=(batch, lower.size))
        ok = checker.is_valid_batch(Q)
        for a, b in zip(Q[ok], Q[~ok], strict=False):
            for _ in range(22):
                m = 0.5 * (a + b)
                if checker.is_valid(m):
                    a = m
                else:
                    b = m
            out += [a, b]
    return np.array(out[:n]).reshape(-1, lower.size)


def _cpu(fn: Any, *args: Any) -> tuple[Any, float]:
    t0 = time.process_time()
    out = fn(*args)
    return out, time.process_time() - t0


def _batched(fn: Any, Q: np.ndarray, batch: int) -> np.ndarray:
    return np.concatenate([fn(Q[i:i + batch]) for i in range(0, Q.shape[0], batch)]) if Q.shape[0] else np.zeros(0)


def first_call_costs() -> dict[str, float]:
    """Seconds from a fresh interpreter to its first HP20D sphere verdict (imports, checker build, first batch): with
    numba's disk cache, and compiling from nothing (the build already runs kernels, so the compile shows there)."""
    code = ("import time; t0 = time.perf_counter();"
            "import numpy as np;"
            "from servoplan.robot.model import load_robot;"
            "from servoplan.robot.scene import Scene;"
            "from servoplan.robot.checking.spheres import SphereCollisionChecker;"
            "c = SphereCollisionChecker(load_robot('hp20d'), Scene()); t1 = time.perf_counter();"
            "c.is_valid_batch(np.zeros((4, 6))); t2 = time.perf_counter();"
            "print(t1 - t0, t2 - t0)")
    out: dict[str, float] = {}
    env = dict(os.environ)
    subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)  # fill cache
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    out["first_call_cached_s"] = float(r.stdout.split()[1])
    with tempfile.TemporaryDirectory() as tmp:
        env["NUMBA_CACHE_DIR"] = tmp
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        out["first_call_compile_s"] = float(r.stdout.split()[1])
    return out


#: a fresh process that builds one robot's sphere checker in its case's scene once and prints the seconds (a second
#: build in the same process would come from its memo, not what a user meets: the caller runs a second process on
#: the same disk cache instead)
_BUILD_CODE = """import json, sys, time
from servoplan.robot.checking.spheres import SphereCollisionChecker
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Scene
spec = json.loads(sys.argv[1])
if spec["mbm"]:
    from pathlib import Path
    from servoplan.bench.mbm import load_problem
    data, base = load_problem(Path(spec["mbm"]), spec["robot"], spec["scene"], spec["pid"])
    robot, scene = load_robot(data["robot"], base), Scene.from_json(data["scene"])
else:
    from servoplan.robot.scene import paper_workspace
    robot, scene = load_robot(spec["robot"]), paper_workspace()
t0 = time.perf_counter()
SphereCollisionChecker(robot, scene)
print(time.perf_counter() - t0)
"""


def first_build_costs(todo: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per robot (its first case), the seconds a fresh process takes to build its sphere checker on an empty cover
    cache (covers fitted, tight pair covers, pair tables: a robot's first use) and then on that cache (every later
    process): ``{robot: {"cold_s", "cached_s", "cache_files", "new_files_cached"}}`` (the files the first process
    wrote to the cache, and those the second added: none when the cache holds all it needs)."""
    out: dict[str, dict[str, float]] = {}
    for c in todo:
        if c["robot"] in out:
            continue
        spec = {"robot": c["robot"].removeprefix("mbm-"), "mbm": c.get("mbm"), "scene": c["scene"],
                "pid": c.get("pid")}
        with tempfile.TemporaryDirectory() as tmp:
            env = {**os.environ, "SERVOPLAN_CACHE_DIR": tmp}
            times, files = [], []
            for _ in range(2):
                r = subprocess.run([sys.executable, "-c", _BUILD_CODE, json.dumps(spec)], env=env,
                                   capture_output=True, text=True, check=True)
                times.append(float(r.stdout.split()[-1]))
                files.append(sum(1 for f in Path(tmp).rglob("*") if f.is_file()))
        out[c["robot"]] = {"cold_s": times[0], "cached_s": times[1], "cache_files": files[0],
                           "new_files_cached": files[1] - files[0]}
        _say(f"  {c['robot']:10s} first build {times[0]:.1f} s on an empty cover cache, {times[1]:.2f} s from it")
    return out


def run_case(case: dict[str, Any], n: int, near: float, batch: int, reps: int,
             rng: np.random.Generator) -> dict[str, Any]:
    """One robot in one scene: timings, settled fraction, disagreements."""
    from servoplan.bench.mbm import micro_configurations
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.checking.spheres import SphereCollisionChecker

    robot, scene = case["model"], case["world"]
    exact = CollisionChecker(robot, scene)
    t0 = time.perf_counter()
    sph = SphereCollisionChecker(robot, scene)
    build_s = time.perf_counter() - t0
    n_near = int(round(near * n))
    if case["data"] is not None:
        Q = micro_configurations(robot, case["data"], rng, n - n_near)
    else:
        Q = robot.random_configurations(rng, n - n_near)
    Qn = near_contact(exact, rng, n_near, robot.lower, robot.upper)
    Q = np.concatenate([Q, Qn])
    Q = Q[rng.permutation(Q.shape[0])]
    sph.stage.flags(Q[:4])  # compile or load the kernel outside the timing
    times: dict[str, list[float]] = {"exact": [], "spheres": [], "kernel": []}
    truth = got = flags = None
    for _ in range(reps):
        truth, t = _cpu(_batched, exact.is_valid_batch, Q, batch)
        times["exact"].append(t)
        sph.reset_counters()
        got, t = _cpu(_batched, sph.is_valid_batch, Q, batch)
        times["spheres"].append(t)
        flags, t = _cpu(_batched, sph.stage.flags, Q, batch)
        times["kernel"].append(t)
    assert truth is not None and got is not None and flags is not None
    every = sph.stage.flags(Q, None, sph.stage.all_self_pairs)  # soundness over every pair, persistent ones too
    us = {k: statistics.median(v) / Q.shape[0] * 1e6 for k, v in times.items()}
    sc = sph.sphere_counters
    summary = sph.stage.summary()
    return {
        "robot": case["robot"], "scene": case["scene"], "configs": int(Q.shape[0]), "near_contact": int(Qn.shape[0]),
        "valid_share": float(truth.mean()),
        "exact_us": us["exact"], "spheres_us": us["spheres"], "kernel_us": us["kernel"],
        "ratio": us["exact"] / us["spheres"] if us["spheres"] > 0 else float("nan"),
        "settled_by_spheres": (sc.sphere_free + sc.proven) / max(sc.sphere_configs, 1),
        "disagreements": int((truth != got).sum()),
        "false_free": int(((every == 0) & ~truth).sum()),
        "persistent_pairs": ";".join(f"{a}/{b}" for a, b in sph.persistent_pairs),
        "tight_pairs": len(sph.refined_pairs),
        "spheres": summary["spheres"], "obstacles": summary["obstacles"], "build_s": build_s,
    }


def _plot(rows: list[dict[str, Any]], path: Path) -> Path:
    fig, axes = figure(ncols=2, width=6.0, height=4.2)
    labels = [f"{r['robot']} {r['scene']}" for r in rows]
    x = np.arange(len(rows))
    ax = axes[0][0]
    for k, (key, name) in enumerate((("exact_us", "exact (coal)"), ("spheres_us", "sphere checker"),
                                     ("kernel_us", "sphere kernel alone"))):
        ax.bar(x + (k - 1) * 0.27, [r[key] for r in rows], width=0.27, label=name)
    ax.axhline(TARGET_US, color="k", ls="--", lw=1, label=f"target {TARGET_US} µs")
    ax.set_yscale("log")
    ax.set_xticks(x, labels, fontsize=7, rotation=50, ha="right", rotation_mode="anchor")
    ax.set_ylabel("CPU µs per configuration (batches)")
    ax.legend(fontsize=7)
    ax.grid(True, axis="y", alpha=0.3, which="both")
    ax = axes[0][1]
    ax.bar(x - 0.2, [r["settled_by_spheres"] for r in rows], width=0.4, label="settled by spheres alone")
    ax.bar(x + 0.2, [r["valid_share"] for r in rows], width=0.4, label="free (exact)")
    ax.set_xticks(x, labels, fontsize=7, rotation=50, ha="right", rotation_mode="anchor")
    ax.set_ylim(0, 1)
    ax.set_ylabel("share of configurations")
    ax.legend(fontsize=7)
    ax.grid(True, axis="y", alpha=0.3)
    return save_figure(fig, path)


def run(args: argparse.Namespace) -> int:
    """Run the cases, write spheres.csv / spheres.png / spheres.md, print a JSON summary."""
    from servoplan.bench.mbm import SCENARIOS

    quick = bool(getattr(args, "quick", False))
    n_total = args.configs or (2000 if quick else 20000)
    reps = args.reps or (3 if quick else 5)
    if n_total < 10 or reps < 1 or args.batch < 1 or not 0 <= args.near < 1:
        _say("bench spheres: --configs >= 10, --reps >= 1, --batch >= 1, 0 <= --near < 1")
        return 2
    robots = [r.strip() for r in args.robots.split(",") if r.strip()]
    bad = [r for r in robots if r not in ("hp20d", "ur5", "panda")]
    if bad:
        _say(f"bench spheres: --robots: unknown robot '{bad[0]}' (hp20d, ur5, panda)")
        return 2
    scenarios = args.scenarios.split(",") if args.scenarios else (list(SCENARIOS[:3]) if quick else list(SCENARIOS))
    if any(s not in SCENARIOS for s in scenarios):
        _say(f"bench spheres: --scenarios: one of {', '.join(SCENARIOS)}")
        return 2
    mbm = mbm_dir(args.mbm_dir)
    rng = np.random.default_rng(args.seed)
    todo = cases(robots, mbm, scenarios, args.seed)
    per_robot: dict[str, int] = {}
    for c in todo:
        per_robot[c["robot"]] = per_robot.get(c["robot"], 0) + 1
    rows = []
    for c in todo:
        n = max(10, n_total // per_robot[c["robot"]])
        row = run_case(c, n, args.near, args.batch, reps, rng)
        _say(f"  {row['robot']:10s} {row['scene']:18s} exact {row['exact_us']:7.2f} µs  spheres "
             f"{row['spheres_us']:7.2f} µs  kernel {row['kernel_us']:6.2f} µs  settled {row['settled_by_spheres']:.0%}"
             f"  disagreements {row['disagreements']}")
        rows.append(row)
    first = {} if args.no_first_call else first_call_costs()
    builds = {} if args.no_first_call else first_build_costs(todo)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "spheres.csv", rows)
    files = ["spheres.csv"]
    if rows:
        _plot(rows, out / "spheres.png")
        files.append("spheres.png")
    robots_summary = {}
    for rb in per_robot:
        rr = [r for r in rows if r["robot"] == rb]
        w = np.array([r["configs"] for r in rr], dtype=float)
        ex = float(np.average([r["exact_us"] for r in rr], weights=w))
        sp = float(np.average([r["spheres_us"] for r in rr], weights=w))
        robots_summary[rb] = {"configs": int(w.sum()), "exact_us": ex, "spheres_us": sp, "ratio": ex / sp,
                              "kernel_us": float(np.average([r["kernel_us"] for r in rr], weights=w)),
                              "settled_by_spheres": float(np.average([r["settled_by_spheres"] for r in rr],
                                                                     weights=w)),
                              "disagreements": int(sum(r["disagreements"] for r in rr)),
                              "false_free": int(sum(r["false_free"] for r in rr))}
    head = ["robot", "scene", "configs", "free", "exact µs", "spheres µs", "kernel µs", "ratio",
            "settled by spheres", "disagreements", "false free", "spheres", "tight pairs", "obstacles", "build s"]
    table = markdown_table(head, [[r["robot"], r["scene"], r["configs"], f"{r['valid_share']:.0%}", r["exact_us"],
                                   r["spheres_us"], r["kernel_us"], r["ratio"], f"{r['settled_by_spheres']:.0%}",
                                   r["disagreements"], r["false_free"], r["spheres"], r["tight_pairs"],
                                   r["obstacles"], r["build_s"]] for r in rows])
    rtable = markdown_table(["robot", "configs", "exact µs", "spheres µs", "kernel µs", "ratio", "settled",
                             "disagreements", "false free"],
                            [[k, v["configs"], v["exact_us"], v["spheres_us"], v["kernel_us"], v["ratio"],
                              f"{v['settled_by_spheres']:.0%}", v["disagreements"], v["false_free"]]
                             for k, v in robots_summary.items()])
    cmd = "servoplan bench spheres" + (" --quick" if quick else "")
    first_txt = (f"First HP20D verdict in a fresh process (imports, checker build, first batch): "
                 f"{first['first_call_cached_s']:.1f} s with numba's disk cache, {first['first_call_compile_s']:.0f} s "
                 f"compiling the kernels from an empty cache (once per machine).\n\n" if first else "")
    if builds:
        first_txt += ("First sphere checker of each robot in a fresh process (covers, tight pair covers and pair "
                      "tables fitted), on an empty cover cache and then on that cache:\n\n"
                      + markdown_table(["robot", "empty cache s", "cached s", "files cached"],
                                       [[k, v["cold_s"], v["cached_s"], v["cache_files"]]
                                        for k, v in builds.items()]) + "\n\n")
    skipped = [r for r in robots if r != "hp20d" and mbm is None]
    md = (f"# Sphere stage vs exact checker\n\n`{cmd}` ({n_total} configurations per robot, {args.near:.0%} of "
          f"them near contact; batches of {args.batch}; CPU µs per configuration, median of {reps} interleaved "
          f"repetitions). Targets: ≤ {TARGET_US} µs amortised and ≥ {TARGET_RATIO:.0f}x the exact checker.\n\n"
          f"Per robot (weighted by configurations):\n\n{rtable}\n\nPer case:\n\n{table}\n\n{first_txt}"
          + (f"Skipped (no MBM data): {', '.join(skipped)}.\n\n" if skipped else "")
          + "![sphere stage](spheres.png)\n")
    write_report(out, "spheres", md, summary=first_table(md))
    files.append("spheres.md")
    sys.stdout.write(json.dumps({"bench": "spheres", "robots": robots_summary, **first, "first_build": builds,
                                 "files": files}, indent=1)
                     + "\n")
    bad_rows = [r for r in rows if r["disagreements"] or r["false_free"]]
    return 1 if bad_rows else 0
