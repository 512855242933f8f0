"""The planner's roadmap, candidate paths, seeds and solution drawn live (the paper's Figs. 3 and 8).

``PlanningView`` implements ``servoplan.planners.events.PlannerEvents``. The planner's thread only stores
the latest arrays and returns; a drawing thread maps vertices to tool-point space (FK of the tool frame,
cached across updates of a growing roadmap), colours edges by state and pushes one line-segment node per
state, at most ``max_rate_hz`` times a second. Nodes: ``/roadmap/edges/{unchecked,valid,collision}``,
``/roadmap/vertices``, ``/roadmap/seeds/<kind>``, ``/path/candidate``, ``/path/solution``. For ``point2d``
the configuration is the point itself, drawn in the plane ``z = plane_z``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from servoplan.contract.errors import InvalidRequest
from servoplan.planners.events import IN_COLLISION, UNCHECKED, VALID

log = logging.getLogger(__name__)

#: edge colours by state (RGB 0-255): unchecked pale amber (thin), valid green, in collision red
EDGE_COLORS = np.zeros((3, 3), dtype=np.uint8)
EDGE_COLORS[UNCHECKED] = (250, 200, 90)
EDGE_COLORS[VALID] = (30, 185, 70)
EDGE_COLORS[IN_COLLISION] = (225, 25, 25)
#: (state, node name, thickness factor): checked edges drawn thicker than the (many) unchecked ones
EDGE_LAYERS = ((UNCHECKED, "unchecked", 1.0), (VALID, "valid", 2.5), (IN_COLLISION, "collision", 2.5))
VERTEX_COLOR = (70, 70, 80)
CANDIDATE_COLOR = (0, 190, 230)
CANDIDATE_REJECTED_COLOR = (255, 110, 0)
SOLUTION_COLOR = (220, 0, 220)
SEED_COLORS = {"collision": (225, 25, 25), "vertex": (130, 60, 230), "uniform": (90, 90, 90),
               "endpoint": (230, 150, 20)}

PointsFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PlanningViewOptions:
    """How the roadmap is drawn.

    Parameters
    ----------
    max_segments
        Most edges drawn per update, in [100, 1e6]; beyond it unchecked edges are thinned evenly
        (checked edges are always drawn). The default keeps software WebGL (no GPU) drawing a 3 000-node
        roadmap in about a second; 15 000 fat-line segments took ~10 s a frame there.
    max_rate_hz
        Most roadmap redraws per second, in (0, 100].
    thickness
        Edge thickness in screen pixels, in (0, 20] (paths are drawn 2-3.5x thicker).
    path_samples
        Points per path segment when a joint-space path is drawn in tool space, in [1, 200].
    plane_z
        Height (m) of the ``point2d`` plane.
    """

    max_segments: int = 3_000
    max_rate_hz: float = 15.0
    thickness: float = 1.0
    path_samples: int = 16
    plane_z: float = 0.02

    def __post_init__(self) -> None:
        if not 100 <= self.max_segments <= 1_000_000:
            raise InvalidRequest("must be in [100, 1e6]", field="max_segments")
        if not 0 < self.max_rate_hz <= 100:
            raise InvalidRequest("must be in (0, 100]", field="max_rate_hz")
        if not 0 < self.thickness <= 20:
            raise InvalidRequest("must be in (0, 20] pixels", field="thickness")
        if not 1 <= self.path_samples <= 200:
            raise InvalidRequest("must be in [1, 200]", field="path_samples")


def densify(path: np.ndarray, samples: int) -> np.ndarray:
    """Joint-space path (k, nq) with ``samples`` linear steps per segment: ((k-1)*samples + 1, nq)."""
    path = np.asarray(path, dtype=float)
    if len(path) < 2:
        return path.copy()
    s = np.linspace(0.0, 1.0, samples, endpoint=False)
    parts = [a + s[:, None] * (b - a) for a, b in zip(path[:-1], path[1:], strict=True)]
    parts.append(path[-1:])
    return np.vstack(parts)


def polyline_segments(points: np.ndarray) -> np.ndarray:
    """Consecutive points (n, 3) as line segments (n-1, 2, 3)."""
    points = np.asarray(points, dtype=np.float32)
    return np.stack([points[:-1], points[1:]], axis=1)


class _PointCache:
    """Tool points of the vertices, recomputed only for rows that changed (roadmaps grow at the end)."""

    def __init__(self, fn: PointsFn) -> None:
        self.fn = fn
        self.Q = np.zeros((0, 0))
        self.P = np.zeros((0, 3))

    def __call__(self, Q: np.ndarray) -> np.ndarray:
        n_old = len(self.Q)
        if n_old and self.Q.shape[1] == Q.shape[1] and len(Q) >= n_old and np.array_equal(Q[:n_old], self.Q):
            new = self.fn(Q[n_old:]) if len(Q) > n_old else np.zeros((0, 3))
            P = np.vstack([self.P, new])
        else:
            P = self.fn(Q) if len(Q) else np.zeros((0, 3))
        self.Q, self.P = Q.copy(), np.asarray(P, dtype=float)
        return self.P


class PlanningView:
    """Receives planner events and draws them (a ``PlannerEvents`` implementation).

    Parameters
    ----------
    server
        The viser server to draw into.
    points_fn
        Maps configurations (n, nq) to drawn points (n, 3), e.g. the tool point by FK. ``None``: the
        configurations are planar points (n, 2) (``point2d``).
    options
        Drawing options; ``None`` for the defaults.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        points_fn: PointsFn | None,
        options: PlanningViewOptions | None = None,
    ) -> None:
        self._server = server
        self.options = options or PlanningViewOptions()
        self._cond = threading.Condition()
        self._pending: dict[str, object] = {}
        self._seeds_pending: list[tuple[np.ndarray, str]] = []
        self._clear = False
        self._busy = False
        self._closed = False
        self._last_roadmap_draw = 0.0
        self._seed_points: dict[str, np.ndarray] = {}
        self._handles: dict[str, viser.SceneNodeHandle] = {}
        self._hidden: set[str] = set()
        self.set_points_fn(points_fn)
        #: figures of the last roadmap draw: vertices, edges, segments drawn, seconds spent
        self.last_draw: dict[str, float] = {}
        self.draw_count = 0
        self._thread = threading.Thread(target=self._run, name="planning-view", daemon=True)
        self._thread.start()

    # --- configuration -------------------------------------------------------------------------
    def set_points_fn(self, points_fn: PointsFn | None) -> None:
        """Change the configuration -> point map (a new robot); clears the point cache."""
        with self._cond:
            self._planar = points_fn is None
            self._points = _PointCache(points_fn if points_fn is not None else self._planar_points)

    def set_layer_visible(self, layer: str, visible: bool) -> None:
        """Show or hide a roadmap layer: ``unchecked``, ``valid``, ``collision`` (edges) or ``vertices``."""
        with self._cond:
            if visible:
                self._hidden.discard(layer)
            else:
                self._hidden.add(layer)
            handle = self._handles.get(f"edges_{layer}") or self._handles.get(layer)
        if handle is not None:
            handle.visible = visible

    def _planar_points(self, Q: np.ndarray) -> np.ndarray:
        Q = np.asarray(Q, dtype=float)
        return np.column_stack([Q[:, 0], Q[:, 1], np.full(len(Q), self.options.plane_z)])

    # --- PlannerEvents (called from the planner's thread; never block) -------------------------
    def roadmap(self, vertices: np.ndarray, edges: np.ndarray, edge_state: np.ndarray) -> None:
        """The roadmap changed: vertices (V, nq), edges (E, 2) vertex indices, edge_state (E,) int8."""
        item = (np.array(vertices, dtype=float), np.array(edges, dtype=np.int64).reshape(-1, 2),
                np.array(edge_state, dtype=np.int8).reshape(-1))
        self._put("roadmap", item)

    def candidate(self, path: np.ndarray, valid: bool) -> None:
        """A candidate path (k, nq) from the graph search, and whether it survived checking."""
        self._put("candidate", (np.array(path, dtype=float), bool(valid)))

    def seeds(self, points: np.ndarray, kind: str) -> None:
        """Enhancement nodes (s, nq) added around seeds of ``kind`` (collision, vertex, uniform or endpoint: around
        the start's or goal's island)."""
        with self._cond:
            self._seeds_pending.append((np.array(points, dtype=float), str(kind)))
            self._cond.notify_all()

    def solution(self, path: np.ndarray) -> None:
        """The final (smoothed, certified) path (k, nq)."""
        self._put("solution", np.array(path, dtype=float))

    # --- control --------------------------------------------------------------------------------
    def clear(self) -> None:
        """Remove the roadmap, seeds and paths (before a new plan); pending updates are dropped."""
        with self._cond:
            self._pending.clear()
            self._seeds_pending.clear()
            self._clear = True
            self._cond.notify_all()

    def flush(self, timeout: float = 10.0) -> bool:
        """Wait until every update received so far is drawn; ``False`` on timeout (seconds)."""
        with self._cond:
            self._last_roadmap_draw = 0.0  # no rate limit for what is pending now
            self._cond.notify_all()
            return self._cond.wait_for(
                lambda: not (self._pending or self._seeds_pending or self._clear or self._busy), timeout)

    def close(self) -> None:
        """Stop the drawing thread."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout=5.0)

    # --- drawing thread -------------------------------------------------------------------------
    def _put(self, key: str, item: object) -> None:
        with self._cond:
            self._pending[key] = item
            self._cond.notify_all()

    def _run(self) -> None:
        period = 1.0 / self.options.max_rate_hz
        while True:
            with self._cond:
                while not (self._closed or self._pending or self._seeds_pending or self._clear):
                    self._cond.wait()
                if self._closed:
                    return
                wait = self._last_roadmap_draw + period - time.monotonic()
                if "roadmap" in self._pending and wait > 0 and not self._clear:
                    self._cond.wait(wait)
                    continue
                pending, self._pending = self._pending, {}
                seeds, self._seeds_pending = self._seeds_pending, []
                clear, self._clear = self._clear, False
                self._busy = True
            try:
                self._draw(pending, seeds, clear)
            except Exception:  # a drawing bug must not kill the viewer (the planner never sees it)
                log.exception("planning view: drawing failed")
            finally:
                with self._cond:
                    self._busy = False
                    if "roadmap" in pending:
                        self._last_roadmap_draw = time.monotonic()
                    self._cond.notify_all()

    def _draw(self, pending: dict[str, object], seeds: list[tuple[np.ndarray, str]], clear: bool) -> None:
        with self._server.atomic():
            if clear:
                for h in self._handles.values():
                    h.remove()
                self._handles.clear()
                self._seed_points.clear()
            if "roadmap" in pending:
                V, E, S = pending["roadmap"]  # type: ignore[misc]
                self._draw_roadmap(V, E, S)
            for points, kind in seeds:
                self._draw_seeds(points, kind)
            if "candidate" in pending:
                path, valid = pending["candidate"]  # type: ignore[misc]
                color = CANDIDATE_COLOR if valid else CANDIDATE_REJECTED_COLOR
                self._draw_path("/path/candidate", path, color, 2.0)
            if "solution" in pending:
                self._draw_path("/path/solution", pending["solution"], SOLUTION_COLOR, 3.5)  # type: ignore[arg-type]

    def _draw_roadmap(self, V: np.ndarray, E: np.ndarray, S: np.ndarray) -> None:
        t0 = time.perf_counter()
        P = self._points(V).astype(np.float32)
        sc = self._server.scene
        n_edges = len(E)
        keep = self.edges_to_draw(S) if len(E) else np.zeros(0, np.int64)
        E, S = E[keep], S[keep]
        for state, name, scale in EDGE_LAYERS:
            mask = np.equal(S, state)
            key = f"edges_{name}"
            if mask.any():
                segs = P[E[mask]]  # (e, 2, 3)
                self._handles[key] = sc.add_line_segments(
                    f"/roadmap/edges/{name}", segs, tuple(int(c) for c in EDGE_COLORS[state]),
                    thickness=self.options.thickness * scale, thickness_units="screen",
                    visible=name not in self._hidden)
            elif key in self._handles:
                self._handles.pop(key).remove()
        if len(P):
            size = 0.05 if self._planar else 0.008
            self._handles["vertices"] = sc.add_point_cloud("/roadmap/vertices", P, VERTEX_COLOR, point_size=size,
                                                           point_shape="circle", precision="float32",
                                                           visible="vertices" not in self._hidden)
        self.draw_count += 1
        self.last_draw = {"vertices": float(len(V)), "edges": float(n_edges), "segments": float(len(E)),
                          "seconds": time.perf_counter() - t0}

    @property
    def handles(self) -> dict[str, Any]:
        """The scene handles drawn now, by layer (``vertices``, ``edges_checked``, ``edges_unchecked``, ...)."""
        return dict(self._handles)

    def edges_to_draw(self, S: np.ndarray) -> np.ndarray:
        """Indices of the edges to draw: all checked ones, unchecked ones thinned to fit ``max_segments``."""
        n = len(S)
        if n <= self.options.max_segments:
            return np.arange(n)
        checked = np.nonzero(S != UNCHECKED)[0]
        unchecked = np.nonzero(S == UNCHECKED)[0]
        room = max(self.options.max_segments - len(checked), 0)
        if room < len(unchecked):
            unchecked = unchecked[np.linspace(0, len(unchecked) - 1, room).astype(np.int64)] if room else unchecked[:0]
        return np.sort(np.concatenate([checked, unchecked]))

    def _draw_seeds(self, points: np.ndarray, kind: str) -> None:
        if points.size == 0:
            return
        P = self._points_fn_direct(points)
        old = self._seed_points.get(kind)
        P = P if old is None else np.vstack([old, P])
        self._seed_points[kind] = P
        size = 0.12 if self._planar else 0.03
        color = SEED_COLORS.get(kind, (0, 0, 0))
        self._handles[f"seeds_{kind}"] = self._server.scene.add_point_cloud(
            f"/roadmap/seeds/{kind}", P.astype(np.float32), color, point_size=size, point_shape="diamond",
            precision="float32")

    def _points_fn_direct(self, Q: np.ndarray) -> np.ndarray:
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        return self._planar_points(Q) if self._planar else np.asarray(self._points.fn(Q), dtype=float)

    def _draw_path(self, name: str, path: np.ndarray, color: tuple[int, int, int], scale: float) -> None:
        path = np.atleast_2d(np.asarray(path, dtype=float))
        if len(path) < 2:
            return
        dense = path if self._planar else densify(path, self.options.path_samples)
        P = self._points_fn_direct(dense)
        key = name.rsplit("/", 1)[-1]
        self._handles[key] = self._server.scene.add_line_segments(
            name, polyline_segments(P), color, thickness=self.options.thickness * scale, thickness_units="screen")
