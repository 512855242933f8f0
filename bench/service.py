"""``servoplan bench service``: /plan through a real uvicorn process vs the same call in-process.

Measures (1) the HTTP + worker-pool overhead of ``POST /plan`` over the in-process ``plan()`` call (p50 of the
difference of medians, one client, warm caches on both sides); (2) 50 concurrent clients sending 500 requests
to 2 workers: errors, p50/p99 latency, throughput; (3) a soak (10 min; ``--quick``: 15 s) with the resident
memory of the server and its workers sampled at the start and the end. ``--target ik`` runs the same harness on
``POST /ik`` (used while no planner is installed).
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import http.client
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from servoplan.bench.report import write_report

HELP = "HTTP service: /plan overhead vs in-process, 50 concurrent clients, memory soak"
EPILOG = """examples:
  servoplan bench service --quick             short run (~1 min)
  servoplan bench service                     full run: 500 requests from 50 clients, 10-minute soak
  servoplan bench service --soak-s 120        full run with a shorter soak
"""

#: the benchmark problem: HP20D, one obstacle, a short joint-space move (warm roadmap after the first call)
PROBLEM: dict[str, Any] = {
    "robot": "hp20d",
    "scene": {
        "obstacles": [{"name": "crate", "shape": "box", "size": [0.4, 0.4, 0.6],
                       "pose": {"xyz": [1.0, 0.3, 0.3], "rpy": [0, 0, 0]}}],
        "target": {"size": [0.30, 0.20, 0.12], "pose": {"xyz": [1.1, 0.0, 0.06], "rpy": [0, 0, 0.3]}},
    },
    "start": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    "goal": [0.8, 0.4, -0.2, 0.0, 0.6, 0.0],
    "planner": "lazyprm",
    "allowed_planning_time": 5.0,
    "seed": 7,
}
IK_BODY: dict[str, Any] = {"robot": "hp20d", "target": {"xyz": [1.0, 0.0, 1.2], "rpy": [0.0, 1.5708, 0.0]},
                           "seed": 0, "restarts": 40, "tolerance": 1e-5, "time_limit": 5.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the service benchmark."""
    parser.add_argument("--target", choices=["plan", "ik"], default="plan", help="route to load (default plan)")
    parser.add_argument("--clients", type=int, default=50, help="concurrent clients (default 50)")
    parser.add_argument("--requests", type=int, default=500, help="requests in the concurrency phase (default 500)")
    parser.add_argument("--workers", type=int, default=2, help="service worker processes (default 2)")
    parser.add_argument("--soak-s", type=float, default=None, help="soak duration in s (default 600; quick 15)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_mb(pid: int | None) -> float:
    if pid is None:
        return 0.0
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _cpu_s(pid: int | None) -> float:
    if pid is None:
        return 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), q)) if values else float("nan")


def _in_process(target: str, n: int) -> tuple[list[float], float]:
    """Latencies (s) of the same request called in this process, warm, and the CPU time (s) per call."""
    if target == "plan":
        from servoplan.planners.api import RoadmapCache, plan
        from servoplan.planners.problem import PlanRequest

        cache = RoadmapCache()

        def call() -> None:
            plan(PlanRequest.from_json(json.loads(json.dumps(PROBLEM))), cache=cache)
    else:
        from servoplan.service.jobs import KINDS, JobEvents, WorkerState

        state = WorkerState(index=0)

        def call() -> None:
            KINDS["ik"](json.loads(json.dumps(IK_BODY)), JobEvents(lambda m: None, 0), lambda: False, state)

    for _ in range(3):
        call()
    out = []
    cpu0 = time.process_time()
    for _ in range(n):
        t0 = time.perf_counter()
        call()
        out.append(time.perf_counter() - t0)
    return out, (time.process_time() - cpu0) / n


class _Service:
    def __init__(self, workers: int, data_dir: str) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("SERVOPLAN_")}
        env.update({"SERVOPLAN_QUEUE_SIZE": "1000", "SERVOPLAN_LOG_LEVEL": "WARNING"})
        self.log = open(Path(data_dir) / "service.log", "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "servoplan.cli", "serve", "--no-viewer", "--port", str(self.port),
             "--data-dir", data_dir, "--workers", str(workers)],
            env=env, stdout=self.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            try:
                h = httpx.get(self.url + "/health", timeout=2).json()
                if h["pool"]["ready"] == workers:
                    self.worker_pids = h["pool"]["worker_pids"]
                    return
            except (httpx.HTTPError, ValueError, KeyError):
                pass
            if self.proc.poll() is not None:
                break
            time.sleep(0.2)
        self.stop()
        raise RuntimeError("the service did not start (see service.log)")

    def cpu_s(self) -> float:
        """CPU time (user + system, s) used so far by the server and its workers."""
        pids = [self.proc.pid, *httpx.get(self.url + "/health", timeout=10).json()["pool"]["worker_pids"]]
        return sum(_cpu_s(p) for p in pids)

    def rss_mb(self) -> tuple[float, float]:
        pids = httpx.get(self.url + "/health", timeout=10).json()["pool"]["worker_pids"]
        return _rss_mb(self.proc.pid), sum(_rss_mb(p) for p in pids)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()


async def _load(url: str, route: str, body: dict, clients: int, total: int | None, duration: float | None,
                progress: Any = None, task_id: Any = None) -> tuple[list[float], dict[str, int], int]:
    """``clients`` concurrent clients sending ``total`` requests (or for ``duration`` s)."""
    latencies: list[float] = []
    codes: dict[str, int] = {}
    sent = 0
    t_end = time.monotonic() + duration if duration else None
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=url, timeout=120, limits=limits) as client:

        async def worker() -> None:
            nonlocal sent
            while True:
                if total is not None and sent >= total:
                    return
                if t_end is not None and time.monotonic() >= t_end:
                    return
                sent += 1
                t0 = time.perf_counter()
                try:
                    r = await client.post(route, json=body)
                    key = str(r.status_code) if r.status_code != 200 else str(r.json().get("status"))
                except httpx.HTTPError as exc:
                    key = type(exc).__name__
                latencies.append(time.perf_counter() - t0)
                codes[key] = codes.get(key, 0) + 1
                if progress is not None:
                    progress.advance(task_id)

        await asyncio.gather(*(worker() for _ in range(clients)))
    return latencies, codes, sent


def run(args: argparse.Namespace) -> int:
    """Run the three phases, write ``service.{csv,png,md}`` under ``args.out``, print the JSON summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rich.progress import Progress

    from servoplan.cli import emit_json

    route, body = ("/plan", PROBLEM) if args.target == "plan" else ("/ik", IK_BODY)
    n_seq = 40 if args.quick else 200
    total = min(args.requests, 200) if args.quick else args.requests
    soak_s = args.soak_s if args.soak_s is not None else (15.0 if args.quick else 600.0)
    ok_status = "SUCCESS"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[tuple[str, str, float]] = []
    summary: dict[str, Any] = {"bench": "service", "target": route, "quick": bool(args.quick),
                               "workers": args.workers, "cores": os.cpu_count()}
    with Progress(transient=True, console=None) as progress, tempfile.TemporaryDirectory() as tmp:
        t_base = progress.add_task("in-process baseline", total=None)
        inproc, inproc_cpu = _in_process(args.target, n_seq)
        progress.remove_task(t_base)
        service = _Service(args.workers, tmp)
        try:
            rss0 = service.rss_mb()
            # one keep-alive connection from the standard library's client (adds ~0.1 ms, unlike httpx's ~1 ms)
            conn = http.client.HTTPConnection("127.0.0.1", service.port, timeout=120)
            payload = json.dumps(body).encode()
            headers = {"Content-Type": "application/json"}

            def call(method: str, path: str, data: bytes | None = None) -> tuple[int, bytes]:
                conn.request(method, path, body=data, headers=headers)
                resp = conn.getresponse()
                return resp.status, resp.read()

            for _ in range(5):  # warm both workers' caches
                call("POST", route, payload)
            t_seq = progress.add_task(f"sequential {route}", total=n_seq)
            seq, health = [], []
            cpu0 = service.cpu_s()
            for _ in range(n_seq):
                t0 = time.perf_counter()
                status, text = call("POST", route, payload)
                seq.append(time.perf_counter() - t0)
                if status != 200:
                    raise RuntimeError(f"{route} answered {status}: {text[:300]!r}")
                t0 = time.perf_counter()
                call("GET", "/health")
                health.append(time.perf_counter() - t0)
                progress.advance(t_seq)
            cpu_seq = service.cpu_s() - cpu0
            conn.close()
            t_conc = progress.add_task(f"{args.clients} clients x {total} requests", total=total)
            t0 = time.perf_counter()
            conc, codes, _ = asyncio.run(_load(service.url, route, body, args.clients, total, None, progress, t_conc))
            wall = time.perf_counter() - t0
            t_soak = progress.add_task(f"soak {soak_s:.0f} s", total=None)
            samples: list[tuple[float, float, float]] = [(0.0, *service.rss_mb())]
            soak_lat: list[float] = []
            soak_codes: dict[str, int] = {}
            t_start = time.monotonic()
            step = max(1.0, soak_s / 60.0)
            while time.monotonic() - t_start < soak_s:
                chunk = min(step, soak_s - (time.monotonic() - t_start))
                lat, cds, _ = asyncio.run(_load(service.url, route, body, 8, None, chunk))
                soak_lat += lat
                for k, v in cds.items():
                    soak_codes[k] = soak_codes.get(k, 0) + v
                samples.append((time.monotonic() - t_start, *service.rss_mb()))
                progress.advance(t_soak)
        finally:
            service.stop()

    p50_in, p50_http = statistics.median(inproc), statistics.median(seq)
    errors = sum(v for k, v in codes.items() if k != ok_status)
    soak_errors = sum(v for k, v in soak_codes.items() if k != ok_status)
    summary.update({
        "in_process_p50_ms": 1000 * p50_in, "http_p50_ms": 1000 * p50_http,
        "overhead_p50_ms": 1000 * (p50_http - p50_in), "overhead_target_ms": 5.0,
        "health_p50_ms": 1000 * statistics.median(health),
        "service_cpu_per_request_ms": 1000 * cpu_seq / n_seq,
        "in_process_cpu_ms": 1000 * inproc_cpu,
        "load_average": os.getloadavg()[0],
        "concurrent": {"clients": args.clients, "requests": total, "errors": errors, "statuses": codes,
                       "p50_ms": 1000 * _pct(conc, 50), "p99_ms": 1000 * _pct(conc, 99),
                       "throughput_rps": total / wall},
        "soak": {"duration_s": soak_s, "requests": len(soak_lat), "errors": soak_errors,
                 "p50_ms": 1000 * _pct(soak_lat, 50), "p99_ms": 1000 * _pct(soak_lat, 99),
                 "rss_server_mb": [samples[0][1], samples[-1][1]], "rss_workers_mb": [samples[0][2], samples[-1][2]]},
        "rss_before_load_mb": {"server": rss0[0], "workers": rss0[1]},
    })
    rows += [("baseline", "in_process_p50_ms", summary["in_process_p50_ms"]),
             ("sequential", "http_p50_ms", summary["http_p50_ms"]),
             ("sequential", "overhead_p50_ms", summary["overhead_p50_ms"]),
             ("sequential", "health_p50_ms", summary["health_p50_ms"]),
             ("sequential", "service_cpu_per_request_ms", summary["service_cpu_per_request_ms"]),
             ("baseline", "in_process_cpu_ms", summary["in_process_cpu_ms"]),
             ("concurrent", "errors", errors), ("concurrent", "p50_ms", summary["concurrent"]["p50_ms"]),
             ("concurrent", "p99_ms", summary["concurrent"]["p99_ms"]),
             ("concurrent", "throughput_rps", summary["concurrent"]["throughput_rps"]),
             ("soak", "requests", len(soak_lat)), ("soak", "errors", soak_errors),
             ("soak", "p99_ms", summary["soak"]["p99_ms"])]
    rows += [("soak_rss", f"t={t:.1f}s server_mb/workers_mb", f"{s:.1f}/{w:.1f}") for t, s, w in samples]
    with open(out / "service.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["phase", "metric", "value"])
        for phase, metric, value in rows:
            w.writerow([phase, metric, f"{value:.4f}" if isinstance(value, float) else value])

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ms = lambda xs: 1000 * np.asarray(xs)  # noqa: E731
    bins = np.linspace(0, max(ms(seq).max(), ms(inproc).max()) * 1.05, 40)
    axes[0].hist(ms(inproc), bins=bins, alpha=0.6, label=f"in-process (p50 {1000 * p50_in:.1f} ms)")
    axes[0].hist(ms(seq), bins=bins, alpha=0.6, label=f"HTTP {route} (p50 {1000 * p50_http:.1f} ms)")
    axes[0].set(xlabel="latency (ms)", ylabel="requests", title="one client, warm")
    axes[0].legend()
    srt = np.sort(ms(conc))
    axes[1].plot(srt, np.arange(1, len(srt) + 1) / len(srt))
    p99 = summary["concurrent"]["p99_ms"]
    axes[1].axvline(p99, ls="--", c="r", label=f"p99 {p99:.0f} ms")
    axes[1].set(xlabel="latency (ms)", ylabel="fraction", title=f"{args.clients} clients, {total} requests, "
                f"{args.workers} workers ({errors} errors)")
    axes[1].legend()
    ts = [s[0] for s in samples]
    axes[2].plot(ts, [s[1] for s in samples], label="server")
    axes[2].plot(ts, [s[2] for s in samples], label=f"{args.workers} workers")
    axes[2].set(xlabel="soak time (s)", ylabel="RSS (MB)", title=f"memory over a {soak_s:.0f} s soak")
    axes[2].set_ylim(bottom=0)
    axes[2].legend()
    fig.tight_layout()
    fig.savefig(out / "service.png", dpi=110)
    plt.close(fig)

    c, s = summary["concurrent"], summary["soak"]
    md = [
        f"### HTTP service (`servoplan bench service{' --quick' if args.quick else ''}`, target `{route}`, "
        f"{args.workers} workers, {os.cpu_count()} cores)",
        "",
        "| measure | value | target |",
        "| --- | --- | --- |",
        f"| in-process call p50 (baseline) | {summary['in_process_p50_ms']:.2f} ms | |",
        f"| HTTP `{route}` p50, one client | {summary['http_p50_ms']:.2f} ms | |",
        f"| **overhead p50** (HTTP − in-process) | **{summary['overhead_p50_ms']:.2f} ms** | ≤ 5 ms |",
        f"| CPU per request, server + workers (in-process: {summary['in_process_cpu_ms']:.2f} ms; includes one "
        f"`GET /health`) | {summary['service_cpu_per_request_ms']:.2f} ms | |",
        f"| `GET /health` p50 | {summary['health_p50_ms']:.2f} ms | |",
        f"| machine load average during the run (2 cores shared) | {summary['load_average']:.1f} | |",
        f"| {c['clients']} clients × {c['requests']} requests: errors | {c['errors']} | 0 |",
        f"| … p50 / p99 latency | {c['p50_ms']:.0f} / {c['p99_ms']:.0f} ms | p99 reported |",
        f"| … throughput | {c['throughput_rps']:.1f} req/s | |",
        f"| soak {s['duration_s']:.0f} s: requests / errors | {s['requests']} / {s['errors']} | 0 errors |",
        f"| soak RSS server start → end | {s['rss_server_mb'][0]:.0f} → {s['rss_server_mb'][1]:.0f} MB | flat |",
        f"| soak RSS workers start → end | {s['rss_workers_mb'][0]:.0f} → {s['rss_workers_mb'][1]:.0f} MB | flat |",
        "",
        "![service benchmark](service.png)",
        "",
    ]
    write_report(out, "service", "\n".join(md))
    emit_json(summary)
    return 0 if errors == 0 and soak_errors == 0 else 1
