"""Worker processes for the CPU-bound work (planning, IK, servo, missions), a bounded queue, progress, cancel.

Planning is pure Python plus native collision checks, so it runs in ``workers`` spawned processes, never in
the event loop. Each worker keeps its own roadmap cache (one ``RoadmapCache`` per process, keyed by robot +
scene inside ``plan``) and the dispatcher sends a task to the idle worker that last served the same
robot + scene, so warm queries stay warm.

The progress protocol a job function sees (``events``), shared with the planners' ``PlannerEvents``:

- ``events.progress(stage: str, percent: float | None = None, message: str | None = None)``: the job is in
  ``stage`` (e.g. ``"plan"``, ``"servo"``), ``percent`` done in [0, 100]; ``message`` goes to the job's log.
- ``events.log(message: str)``: one line of the job's partial log.
- ``roadmap``/``candidate``/``seeds``/``solution``: the planner hooks (summarised into the log/progress).
- ``should_stop() -> bool``: polled by the job; true once the job was cancelled or ran over its time.

Messages travel worker -> parent over one pipe per worker (a killed worker cannot corrupt a shared queue).

Job kinds: the shipped ones are ``plan`` (a plan request in, a plan result out), ``ik``, ``servo`` and
``mission`` (``KINDS``). A job plugin adds more: a module (or ``.py`` file) that calls ``register_kind`` when it is
imported, named in ``JobManager(plugins=...)`` (the service and ``servoplan worker``: ``SERVOPLAN_JOB_PLUGINS``); every
worker process loads it too.
The tests register their ``sleep`` kind this way (``tests/support/jobs.py``).

This is the embedded job runner. Scaled out (``SERVOPLAN_QUEUE_URL``), ``service/queue.py`` sends jobs to a
Redis queue and ``service/worker.py`` (``servoplan worker``) runs them in this same pool on other hosts.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import hashlib
import itertools
import json
import logging
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any

import numpy as np

from servoplan.contract.errors import Busy, InvalidRequest, InvalidRobot, ServoplanError

log = logging.getLogger("servoplan.service.jobs")

#: lines of partial log kept per job
MAX_LOG_LINES = 200
#: seconds between two progress messages of the same stage sent by a worker
PROGRESS_INTERVAL_S = 0.1


# ====================================================================== worker side
def clean_json(obj: Any) -> Any:
    """``obj`` made JSON-safe: numpy scalars/arrays to Python, NaN/Inf to ``None``, tuples to lists."""
    if isinstance(obj, dict):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [clean_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean_json(obj.tolist())
    if isinstance(obj, np.generic):
        return clean_json(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str | int | bool):
        return obj
    return str(obj)


class JobEvents:
    """What a job function reports through (see the module docstring); sends to the parent, throttled."""

    def __init__(self, send: Callable[[tuple], None], seq: int, budget_s: float | None = None,
                 quiet: bool = False) -> None:
        self._send = (lambda msg: None) if quiet else send
        self._seq = seq
        self._stage = ""
        self._last = 0.0
        self._t0 = time.monotonic()
        self._budget = budget_s

    def progress(self, stage: str, percent: float | None = None, message: str | None = None) -> None:
        """Report ``stage`` and ``percent`` (0-100; estimated from the time budget when ``None``)."""
        now = time.monotonic()
        if percent is None and self._budget:
            percent = 100.0 * (now - self._t0) / self._budget
        pct = None if percent is None or not math.isfinite(percent) else float(min(max(percent, 0.0), 100.0))
        if stage != self._stage or message is not None or now - self._last >= PROGRESS_INTERVAL_S:
            self._stage, self._last = stage, now
            self._send(("progress", self._seq, str(stage)[:64], pct, None if message is None else str(message)))

    def log(self, message: str) -> None:
        """Append one line to the job's partial log."""
        self._send(("log", self._seq, str(message)[:1000]))

    # planner hooks (servoplan.planners.events.PlannerEvents)
    def roadmap(self, vertices: np.ndarray, edges: np.ndarray, edge_state: np.ndarray) -> None:
        """Roadmap size as progress of the ``roadmap`` stage."""
        self.progress("roadmap")
        self._roadmap_size = (len(vertices), len(edges))

    def candidate(self, path: np.ndarray, valid: bool) -> None:
        """A candidate path: one log line."""
        verdict = "valid" if valid else "in collision"
        self.progress("search", message=f"candidate path of {len(path)} waypoints {verdict}")

    def seeds(self, points: np.ndarray, kind: str) -> None:
        """Enhancement nodes: one log line."""
        self.progress("enhance", message=f"{len(points)} {kind} enhancement nodes")

    def solution(self, path: np.ndarray) -> None:
        """The final path: one log line."""
        self.progress("solution", message=f"solution with {len(path)} waypoints")

    # servo hook (servoplan.vision.servo.ServoEvents) and mission hook
    total_iterations: int | None = None

    def servo_frame(self, iteration: int, error_px: float, T_world_cam: np.ndarray, q: np.ndarray | None,
                    image: np.ndarray | None, corners: np.ndarray | None) -> None:
        """One control period: progress = iteration / max_iterations."""
        pct = 100.0 * iteration / self.total_iterations if self.total_iterations else None
        self.progress("servo", pct)
        if iteration % 100 == 0:
            err = "nan" if error_px is None or not math.isfinite(error_px) else f"{error_px:.2f}"
            self.log(f"servo iteration {iteration}: error {err} px")

    def stage(self, info: dict) -> None:
        """A mission stage finished (``{"name", "status", "time_s"}``): one log line."""
        name = str(info.get("name", "stage"))
        t = info.get("time_s")
        took = f" ({t:.2f} s)" if isinstance(t, int | float) else ""
        self.progress(name, message=f"stage {name}: {info.get('status')}{took}")


@dataclass
class WorkerState:
    """What one worker process keeps between tasks."""

    index: int
    _roadmap_cache: Any = None

    def roadmap_cache(self) -> Any:
        """This worker's ``RoadmapCache`` (created on first use)."""
        if self._roadmap_cache is None:
            from servoplan.planners.api import RoadmapCache

            self._roadmap_cache = RoadmapCache()
        return self._roadmap_cache


def _job_plan(payload: dict, events: JobEvents, should_stop: Callable[[], bool], state: WorkerState) -> dict:
    from servoplan.planners.api import plan
    from servoplan.planners.problem import PlanRequest

    events.progress("validate", 0.0)
    request = PlanRequest.from_json(payload)
    events.progress("plan")
    result = plan(request, cache=state.roadmap_cache(), events=events, should_stop=should_stop)
    return result.to_json()


def _job_ik(payload: dict, events: JobEvents, should_stop: Callable[[], bool], state: WorkerState) -> dict:
    from servoplan.robot.kinematics import IKOptions, ik
    from servoplan.robot.model import load_robot
    from servoplan.robot.scene import Pose, Scene

    if payload["robot"] == "point2d":
        raise InvalidRobot("point2d has no links: IK applies to arms", field="robot")
    robot = load_robot(payload["robot"])
    target = payload["target"]
    link = target.get("link")
    if link is not None:
        try:
            robot.frame_id(link)
        except ServoplanError as exc:
            raise InvalidRequest(exc.message, field="target.link") from None
    q0 = robot.validate_q(payload["q0"], "q0", check_limits=False) if "q0" in payload else None
    is_valid = None
    if payload.get("scene") is not None:
        from servoplan.robot.checking.factory import default_checker

        checker = default_checker(robot, Scene.from_json(payload["scene"]))
        is_valid = checker.is_valid
    options = IKOptions(tolerance=payload["tolerance"], restarts=payload["restarts"], time_limit=payload["time_limit"])
    T = Pose(xyz=target["xyz"], rpy=target.get("rpy", [0.0, 0.0, 0.0])).matrix()
    res = ik(robot, T, frame=link, q0=q0, rng=np.random.default_rng(payload["seed"]), is_valid=is_valid,
             options=options)
    return {"status": "SUCCESS" if res.success else "NO_IK_SOLUTION", **res.to_json()}


def _job_servo(payload: dict, events: JobEvents, should_stop: Callable[[], bool], state: WorkerState) -> dict:
    from servoplan.vision.servo import ServoRequest, run_servo

    events.progress("validate", 0.0)
    request = ServoRequest.from_json(payload)
    events.total_iterations = getattr(request, "max_iterations", None)
    events.progress("servo")
    return run_servo(request, events=events, should_stop=should_stop).to_json()


def _job_mission(payload: dict, events: JobEvents, should_stop: Callable[[], bool], state: WorkerState) -> dict:
    from servoplan.mission import run_mission

    result = run_mission(payload, events=events, should_stop=should_stop)
    return result.to_json() if hasattr(result, "to_json") else result


#: a job function: ``(payload, events, should_stop, state) -> JSON result``
JobFunction = Callable[[dict, JobEvents, Callable[[], bool], WorkerState], dict]

#: job kind -> function; the shipped kinds (plan request in, plan result out; IK; servo; mission). More kinds
#: come from job plugins (``register_kind``, ``SERVOPLAN_JOB_PLUGINS``).
KINDS: dict[str, JobFunction] = {
    "plan": _job_plan,
    "ik": _job_ik,
    "servo": _job_servo,
    "mission": _job_mission,
}
BUILTIN_KINDS = frozenset(KINDS)

_loaded_plugins: dict[str, Any] = {}

#: what a worker runs once before its first task (``register_warmup``); the shipped one loads the compiled kernels
WARMUPS: list[Callable[[], None]] = []
#: seconds a worker waits for its warm-ups before it takes tasks anyway (a cold numba compile takes ~15-60 s)
WARMUP_MAX_S = 300.0


def register_kind(name: str, fn: JobFunction) -> None:
    """Add job kind ``name`` (a plugin calls this when it is imported); a shipped kind cannot be replaced."""
    if not name or not isinstance(name, str):
        raise ValueError("a job kind needs a non-empty name")
    if name in BUILTIN_KINDS and KINDS.get(name) is not fn:
        raise ValueError(f"job kind {name!r} is built in")
    KINDS[name] = fn


def register_warmup(fn: Callable[[], None]) -> None:
    """Run ``fn`` in every worker once, before the worker takes its first task (a plugin calls this when it is
    imported, e.g. to load a model). A task's time budget starts when its worker starts it, so a slow warm-up
    delays the first tasks but does not eat their budget."""
    if fn not in WARMUPS:
        WARMUPS.append(fn)


def split_plugins(text: str | None) -> list[str]:
    """The plugins of a comma-separated list (``Settings.job_plugins``, ``SERVOPLAN_JOB_PLUGINS``), in order."""
    return list(dict.fromkeys(p.strip() for p in (text or "").split(",") if p.strip()))


def load_plugins(specs: Sequence[str]) -> list[Any]:
    """Import each job plugin once (a module name, or the path of a ``.py`` file); its import registers kinds.
    Returns the plugins' modules, in order.

    Worker processes load the same list before their first task, so a plugin's kinds run there too. A plugin
    may also define ``ROUTER`` (a FastAPI ``APIRouter``): ``create_app`` serves it behind the API key.
    """
    import importlib
    import importlib.util

    for spec in specs:
        if spec in _loaded_plugins:
            continue
        if spec.endswith(".py"):
            path = os.path.abspath(spec)
            name = "servoplan_job_plugin_" + hashlib.blake2b(path.encode(), digest_size=6).hexdigest()
            loader_spec = importlib.util.spec_from_file_location(name, path)
            if loader_spec is None or loader_spec.loader is None or not os.path.isfile(path):
                raise ValueError(f"job plugin {spec!r}: no such file")
            module = importlib.util.module_from_spec(loader_spec)
            sys.modules[name] = module
            loader_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(spec)
        _loaded_plugins[spec] = module
    return [_loaded_plugins[spec] for spec in specs]


def _prewarm() -> None:
    """Import the planning stack before the first task (the import costs ~1 s, not the request)."""
    for name in ("servoplan.planners.api", "servoplan.planners.problem", "servoplan.vision.servo"):
        with contextlib.suppress(Exception):
            __import__(name)


def _warm_checker() -> None:
    """Load the compiled kernels, the default checker's and the Lazy PRM's, and the embedded HP20D's part of the
    sphere stage (``spheres.warm``, ``lazy_prm.load_kernels``): ~1-2 s from numba's cache, ~15-60 s for the
    compile itself, once per machine."""
    from servoplan.planners.lazy_prm import load_kernels
    from servoplan.robot.checking.spheres import warm

    warm()
    load_kernels()


register_warmup(_warm_checker)


def _run_warmups(timeout: float) -> None:
    """Every registered warm-up, in a thread joined for at most ``timeout`` s (a hung warm-up must not keep the
    worker from its tasks); a failing one is logged and skipped (the task that needs it then fails clearly)."""

    def run() -> None:
        for fn in list(WARMUPS):
            try:
                fn()
            except Exception:
                log.exception("worker warm-up %s failed", getattr(fn, "__name__", fn))

    thread = threading.Thread(target=run, name="warm-up", daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        log.warning("worker warm-up still running after %.0f s; taking tasks", timeout)


def worker_main(index: int, tasks: Connection, out: Connection, cancel_seq: Any, parent_pid: int,
                plugins: Sequence[str] = ()) -> None:
    """Body of one worker process: receive a task, run it, send messages back; exit on ``None`` or EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the parent, which stops us
    load_plugins(plugins)
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_WARN)  # OMPL prints Info lines on the process's stdout, outside the JSON logs
    state = WorkerState(index=index)
    send_lock = threading.Lock()

    def send(msg: tuple) -> None:
        with send_lock:
            try:
                out.send(msg)
            except (BrokenPipeError, ConnectionResetError, EOFError):
                os._exit(0)  # the parent is gone (killed): nobody wants this task's result any more

    _prewarm()
    send(("ready", os.getpid()))
    _run_warmups(WARMUP_MAX_S)
    send(("warm", os.getpid()))
    while True:
        try:
            while not tasks.poll(1.0):
                if os.getppid() != parent_pid:
                    return
            task = tasks.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        seq, kind, payload, budget, report = task

        def should_stop(seq: int = seq) -> bool:
            return cancel_seq.value == seq or os.getppid() != parent_pid

        send(("started", seq))  # the task's time budget starts here, not when it was queued to this worker
        events = JobEvents(send, seq, budget, quiet=not report)
        try:
            result = KINDS[kind](payload, events, should_stop, state)
            send(("done", seq, clean_json(result)))
        except ServoplanError as exc:
            send(("error", seq, {"status": exc.status, "message": exc.message, "field": exc.field,
                                 "http_status": exc.http_status}))
        except ModuleNotFoundError as exc:
            if not (exc.name or "").startswith("servoplan"):
                raise
            send(("error", seq, {"status": "NOT_AVAILABLE", "message": f"{kind} is not available in this build "
                                 f"({exc.name} is missing)", "field": None, "http_status": 501}))
        except Exception as exc:  # a bug in a job: report it, keep the worker
            log.exception("job %s (%s) failed", seq, kind)
            send(("error", seq, {"status": "INTERNAL", "message": f"{type(exc).__name__}: {exc}"[:500],
                                 "field": None, "http_status": 500}))


# ====================================================================== parent side
@dataclass(eq=False)
class Task:
    """One unit of work: a persisted job (``job_id``) or a synchronous call (``job_id is None``)."""

    seq: int
    kind: str
    payload: dict
    job_id: str | None
    affinity: str | None
    budget_s: float
    future: concurrent.futures.Future = field(default_factory=concurrent.futures.Future)
    submitted: float = field(default_factory=time.monotonic)
    started: float | None = None
    worker: int | None = None
    cancel_reason: str | None = None
    cancel_at: float | None = None
    # live view of a persisted job
    state: str = "QUEUED"
    progress: float = 0.0
    stage: str = "queued"
    log: deque = field(default_factory=lambda: deque(maxlen=MAX_LOG_LINES))
    started_at: float | None = None
    dirty_at: float = 0.0
    version: int = 0


@dataclass(eq=False)
class _Worker:
    index: int
    proc: Any
    tasks: Connection
    out: Connection
    cancel_seq: Any
    pid: int | None = None
    task: Task | None = None
    affinity: str | None = None
    served: int = 0
    ready: bool = False  # imported the planning stack
    warm: bool = False  # ran its warm-ups (``register_warmup``): its tasks start without waiting for them
    dead: bool = False


def affinity_key(kind: str, payload: dict) -> str:
    """Which robot + scene a task works on (tasks with the same key go to the same worker when it is idle)."""
    text = json.dumps([kind, payload.get("robot"), payload.get("scene"), payload.get("bounds")],
                      sort_keys=True, default=str)
    return hashlib.blake2b(text.encode(), digest_size=8).hexdigest()


class JobManager:
    """The worker pool, its bounded queue and the live state of running jobs.

    Parameters
    ----------
    workers : number of worker processes.
    queue_size : tasks that may wait for a worker; one more raises ``Busy`` (HTTP 503).
    store : a ``Store`` for persisted jobs (``None``: synchronous tasks only).
    cancel_grace_s : seconds a cancelled/overdue task has to stop by itself before its worker is killed.
    retry_after_s : the Retry-After (s) a ``Busy`` message suggests.
    reserve_sync : keep the last idle worker for synchronous calls (the service); a queue worker
        (``servoplan worker``) runs only jobs and turns this off.
    plugins : job plugins to load here and in every worker (module names or ``.py`` paths); each registers its
        kinds with ``register_kind``.
    """

    def __init__(self, workers: int = 2, queue_size: int = 100, store: Any = None, cancel_grace_s: float = 2.0,
                 retry_after_s: int = 2, reserve_sync: bool = True, plugins: Sequence[str] = ()) -> None:
        self.plugins = list(dict.fromkeys(plugins))
        load_plugins(self.plugins)
        self.n_workers = workers
        self.reserve_sync = reserve_sync
        self.queue_size = queue_size
        self.store = store
        self.cancel_grace_s = cancel_grace_s
        self.retry_after_s = retry_after_s
        self._ctx = mp.get_context("spawn")
        self._lock = threading.RLock()
        self._pending: deque[Task] = deque()
        self._workers: list[_Worker] = []
        self._by_seq: dict[int, Task] = {}
        self._by_job: dict[str, Task] = {}
        self._seq = itertools.count(1)
        self._stop = threading.Event()
        self._wake_r, self._wake_w = self._ctx.Pipe(duplex=False)
        self._reader: threading.Thread | None = None
        self._startup_failures = 0
        self.counters = {"submitted": 0, "done": 0, "failed": 0, "cancelled": 0, "rejected": 0, "killed": 0}

    # ----------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Spawn the workers and the thread that reads their messages."""
        for i in range(self.n_workers):
            self._workers.append(self._spawn(i))
        self._reader = threading.Thread(target=self._read_loop, name="servoplan-jobs", daemon=True)
        self._reader.start()

    def _spawn(self, index: int) -> _Worker:
        task_r, task_w = self._ctx.Pipe(duplex=False)
        out_r, out_w = self._ctx.Pipe(duplex=False)
        cancel_seq = self._ctx.Value("q", -1, lock=False)
        proc = self._ctx.Process(target=worker_main,
                                 args=(index, task_r, out_w, cancel_seq, os.getpid(), self.plugins),
                                 name=f"servoplan-worker-{index}", daemon=True)
        proc.start()
        task_r.close()
        out_w.close()
        return _Worker(index=index, proc=proc, tasks=task_w, out=out_r, cancel_seq=cancel_seq, pid=proc.pid)

    def shutdown(self, timeout: float = 3.0) -> None:
        """Stop the workers; persisted jobs still queued or running end ``ABORTED``."""
        self._stop.set()
        with self._lock:
            active = list(self._by_seq.values())
            self._pending.clear()
            for w in self._workers:
                with contextlib.suppress(OSError):
                    w.tasks.send(None)
        for task in active:
            self._finish(task, "ABORTED", None, {"status": "ABORTED", "message": "the service stopped"})
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        deadline = time.monotonic() + timeout
        for w in self._workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(1.0)
        if self._reader is not None:
            self._reader.join(2.0)

    # ----------------------------------------------------------- submit / cancel
    def submit(self, kind: str, payload: dict, *, job_id: str | None = None, budget_s: float = 60.0,
               affinity: str | None = None) -> Task:
        """Queue a task; ``Busy`` when ``queue_size`` tasks already wait and no worker is idle."""
        if kind not in KINDS:
            raise ValueError(f"unknown job kind {kind}")
        with self._lock:
            if all(w.dead for w in self._workers):
                raise Busy("no worker process is running (see the service log)")
            if self._stop.is_set():
                raise Busy("the service is stopping")
            task = Task(seq=next(self._seq), kind=kind, payload=payload, job_id=job_id,
                        affinity=affinity or affinity_key(kind, payload), budget_s=budget_s)
            self._by_seq[task.seq] = task
            if job_id is not None:
                self._by_job[job_id] = task
            self._pending.append(task)
            self._dispatch()
            if task.worker is None and len(self._pending) > self.queue_size:
                self._pending.remove(task)
                self._by_seq.pop(task.seq, None)
                if job_id is not None:
                    self._by_job.pop(job_id, None)
                self.counters["rejected"] += 1
                raise Busy(f"the worker queue is full ({self.queue_size} waiting); retry in {self.retry_after_s} s")
            self.counters["submitted"] += 1
        return task

    def cancel(self, job_id: str, reason: str = "CANCELLED") -> bool:
        """Ask a queued or running job to stop; ``False`` if it is not active here."""
        with self._lock:
            task = self._by_job.get(job_id)
            if task is None:
                return False
            cancelled = self._stop_locked(task, reason)
        if cancelled:
            self._finish(task, "CANCELLED", None, {"status": "CANCELLED", "message": "cancelled before it started"})
        return True

    def cancel_task(self, task: Task, reason: str = "CANCELLED") -> None:
        """Stop a task (e.g. a synchronous call whose client went away), queued or running."""
        with self._lock:
            if task.seq not in self._by_seq:
                return
            queued = self._stop_locked(task, reason)
        if queued:
            self._finish(task, "CANCELLED", None, {"status": "CANCELLED", "message": "cancelled before it started"})

    def _stop_locked(self, task: Task, reason: str) -> bool:
        """Take a queued ``task`` off the queue (``True``) or ask its worker to stop it (``False``); hold ``_lock``."""
        if task.worker is None:
            with contextlib.suppress(ValueError):
                self._pending.remove(task)
            return True
        self._signal_stop(task, reason)
        return False

    def _signal_stop(self, task: Task, reason: str) -> None:
        if task.cancel_reason is None:
            task.cancel_reason = reason
            task.cancel_at = time.monotonic()
            task.log.append(f"{reason.lower()}: stop requested")
            task.version += 1
            self._workers[task.worker].cancel_seq.value = task.seq

    def wait_ready(self, timeout: float = 60.0) -> bool:
        """Block until every worker has imported the planning stack and run its warm-ups (``True``) or ``timeout``
        s passed."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(w.warm or w.dead for w in self._workers):
                return True
            time.sleep(0.02)
        return False

    def live(self, job_id: str) -> Task | None:
        """The in-memory task of an active job (fresher than the store), if any."""
        return self._by_job.get(job_id)

    def status(self) -> dict[str, Any]:
        """Pool state for ``/health``."""
        with self._lock:
            return {
                "workers": self.n_workers,
                "alive": sum(1 for w in self._workers if w.proc.is_alive()),
                "ready": sum(1 for w in self._workers if w.ready and w.proc.is_alive()),
                "warm": sum(1 for w in self._workers if w.warm and w.proc.is_alive()),
                "busy": sum(1 for w in self._workers if w.task is not None),
                "pending": len(self._pending),
                "queue_size": self.queue_size,
                "worker_pids": [w.pid for w in self._workers],
                **self.counters,
            }

    # ----------------------------------------------------------- internals
    def _dispatch(self) -> None:
        """Hand pending tasks to idle workers (caller holds the lock).

        Synchronous calls (``/plan``, ``/ik``) go before queued jobs, and with two or more workers the jobs
        (servo, missions) never take the last idle worker: a long mission cannot starve the synchronous routes.
        """
        while self._pending:
            idle = [w for w in self._workers if w.task is None and not w.dead and w.proc.is_alive()]
            if not idle:
                return
            idle = [w for w in idle if w.warm] or idle  # a warming worker only when no warm one is idle
            task = next((t for t in self._pending if t.job_id is None), None)
            if task is None:
                running_jobs = sum(1 for w in self._workers if w.task is not None and w.task.job_id is not None)
                usable = sum(1 for w in self._workers if not w.dead)
                if self.reserve_sync and usable > 1 and running_jobs >= usable - 1:
                    return
                task = self._pending[0]
            worker = next((w for w in idle if w.affinity == task.affinity), None)
            worker = worker or next((w for w in idle if w.affinity is None), idle[0])
            self._pending.remove(task)
            task.worker = worker.index
            worker.task = task
            worker.affinity = task.affinity
            try:
                worker.tasks.send((task.seq, task.kind, task.payload, task.budget_s, task.job_id is not None))
            except OSError:  # the worker died under us: the reader loop will respawn it and fail the task
                log.warning("worker %d unreachable", worker.index)

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            conns = {w.out: w for w in self._workers if not w.dead}
            try:
                ready = wait([*conns, self._wake_r], timeout=0.2)
            except OSError:
                ready = []
            for conn in ready:
                if conn is self._wake_r:
                    with contextlib.suppress(EOFError, OSError):
                        self._wake_r.recv()
                    continue
                worker = conns[conn]
                try:
                    msg = conn.recv()
                except (EOFError, OSError):
                    self._worker_died(worker)
                    continue
                self._handle(worker, msg)
            self._watchdog()

    def _handle(self, worker: _Worker, msg: tuple) -> None:
        kind = msg[0]
        if kind == "ready":
            worker.pid = msg[1]
            worker.ready = True
            self._startup_failures = 0
            return
        if kind == "warm":
            worker.warm = True
            return
        task = self._by_seq.get(msg[1])
        if task is None:
            return
        if kind == "started":
            task.started = time.monotonic()  # the budget's clock (the watchdog's)
            if task.cancel_at is not None:  # cancelled while it waited for its worker: its grace starts now
                task.cancel_at = task.started
            task.state = "RUNNING"
            task.stage = "started"
            task.started_at = time.time()
            task.version += 1
            if task.job_id and self.store is not None:
                self.store.update_job(task.job_id, state="RUNNING", stage="started", started_at=task.started_at)
        elif kind == "progress":
            _, _, stage, pct, message = msg
            task.stage = stage
            if pct is not None:
                task.progress = pct
            if message:
                task.log.append(message)
            task.version += 1
            self._persist_progress(task)
        elif kind == "log":
            task.log.append(msg[2])
            task.version += 1
            self._persist_progress(task)
        elif kind in ("done", "error"):
            with self._lock:
                worker.task = None
                worker.served += 1
            if kind == "done":
                state = "CANCELLED" if task.cancel_reason == "CANCELLED" else "DONE"
                self._finish(task, state, msg[2], None)
            else:
                err = msg[2]
                if task.cancel_reason == "CANCELLED":
                    self._finish(task, "CANCELLED", None, {"status": "CANCELLED", "message": err.get("message")})
                else:
                    self._finish(task, "FAILED", None, err)
            with self._lock:
                self._dispatch()

    def _persist_progress(self, task: Task) -> None:
        if task.job_id is None or self.store is None:
            return
        now = time.monotonic()
        if now - task.dirty_at >= 0.5:
            task.dirty_at = now
            self.store.update_job(task.job_id, progress=task.progress, stage=task.stage, log=list(task.log))

    def _finish(self, task: Task, state: str, result: dict | None, error: dict | None) -> None:
        with self._lock:
            if self._by_seq.pop(task.seq, None) is None:
                return  # already finished (e.g. killed, then its last message arrived)
            if task.job_id is not None:
                self._by_job.pop(task.job_id, None)
        task.state = state
        task.version += 1
        if state == "DONE":
            task.progress = 100.0
        task.stage = state.lower()
        key = {"DONE": "done", "FAILED": "failed"}.get(state, "cancelled")
        self.counters[key] += 1
        if task.job_id is not None and self.store is not None:
            try:
                self.store.update_job(task.job_id, state=state, stage=task.stage, progress=task.progress,
                                      log=list(task.log), result=result, error=error, finished_at=time.time())
            except Exception:
                log.exception("could not persist job %s", task.job_id)
        if not task.future.done():
            task.future.set_result({"state": state, "result": result, "error": error})

    def _worker_died(self, worker: _Worker) -> None:
        """Respawn a worker whose pipe closed; fail its task."""
        with self._lock:
            task = worker.task
            worker.task = None
            with contextlib.suppress(Exception):
                worker.proc.join(0.5)
            code = worker.proc.exitcode
            if self._stop.is_set():
                return
            if not worker.ready:
                self._startup_failures += 1
            if self._startup_failures >= 3:
                log.error("worker %d (pid %s) exited with %s before it was ready; not respawning",
                          worker.index, worker.pid, code)
                worker.dead = True
            else:
                log.warning("worker %d (pid %s) exited with %s; respawning", worker.index, worker.pid, code)
                self._workers[worker.index] = self._spawn(worker.index)
            orphans: list[Task] = []
            if all(w.dead for w in self._workers):
                orphans = list(self._pending)
                self._pending.clear()
        for orphan in orphans:
            self._finish(orphan, "FAILED", None, {"status": "INTERNAL", "message": "no worker process could start",
                                                  "field": None, "http_status": 500})
        if task is not None:
            if task.cancel_reason == "CANCELLED":
                self._finish(task, "CANCELLED", None, {"status": "CANCELLED", "message": "worker stopped"})
            elif task.cancel_reason == "TIMED_OUT":
                self._finish(task, "FAILED", None, {"status": "TIMED_OUT", "message":
                                                    f"over its time budget of {task.budget_s:.3g} s",
                                                    "field": None, "http_status": 200})
            else:
                self._finish(task, "FAILED", None, {"status": "INTERNAL", "message": f"worker exited ({code})",
                                                    "field": None, "http_status": 500})
        with self._lock:
            self._dispatch()

    def _watchdog(self) -> None:
        now = time.monotonic()
        to_kill = []
        with self._lock:
            for w in self._workers:
                task = w.task
                if task is None or task.started is None:
                    continue  # not started yet (its worker is still warming up): it stops on its first poll
                if task.cancel_reason is None and now - task.started > task.budget_s:
                    self._signal_stop(task, "TIMED_OUT")
                if task.cancel_at is not None and now - task.cancel_at > self.cancel_grace_s:
                    to_kill.append(w)
        for w in to_kill:
            log.warning("killing worker %d (pid %s): its task did not stop", w.index, w.pid)
            self.counters["killed"] += 1
            w.proc.kill()
            # the pipe's EOF reaches _read_loop, which respawns the worker and finishes the task
