"""Pictures of an episode: a text frame (``render_mode="ansi"``) and an image (``"rgb_array"``).

The env gathers what a frame shows into a :class:`FrameState` (:meth:`FieldVisionEnv._frame_state`);
:func:`ansi_frame` writes it as text and :class:`FrameRenderer` draws it with matplotlib's Agg canvas
(no display needed): on the left the field, each drone's survey path and its position (the
``pathloss`` model's own positions; for the other models, whose links do not depend on where the
drones are, the same nominal paths), and each drone's link to the ground station coloured by its
bandwidth (grey and dashed while down); on the right each drone's queue and battery, and the edge's
and cloud's uploads in flight and compute jobs. Described in ``docs/simulator.md#rendering``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from fv_sb3.env.layout import ACTIONS, BANDWIDTH_SCALE_MBPS

FRAME_SIZE_PX = (800, 450)
"""Width and height of an ``rgb_array`` frame, pixels."""
_DPI = 100


@dataclass
class FrameState:
    """What one frame shows: the state after step ``t`` (arrays in agent order)."""

    t: int
    max_steps: int
    network_model: str
    agents: tuple[str, ...]
    queue: np.ndarray
    """chunks queued per drone"""
    pending: np.ndarray
    """chunks still to arrive per drone"""
    uploads: np.ndarray
    """uploads in flight per drone"""
    battery: np.ndarray
    load_mb: np.ndarray
    bandwidth_mbps: np.ndarray
    latency_ms: np.ndarray
    loss: np.ndarray
    connected: np.ndarray
    last_action: tuple[int, ...] | None
    """each drone's action at step ``t`` (None at reset)"""
    queue_max: int
    """the most chunks a drone's queue can hold in this scenario (scales the queue bars)"""
    edge_uploads: int
    cloud_uploads: int
    edge_jobs: int
    """compute jobs waiting or running at the edge (``completion_mode: compute``; 0 in the release's model)"""
    cloud_jobs: int
    edge_load_mb: float
    cloud_load_mb: float
    done: int
    lost: int
    total: int
    positions_m: np.ndarray
    """(drones, 2): each drone's x, y on the field"""
    paths_m: np.ndarray
    """(drones, points, 2): each drone's survey path"""
    field_m: tuple[float, float]
    station_m: tuple[float, float]


def _action_name(state: FrameState, i: int) -> str:
    return "-" if state.last_action is None else ACTIONS[state.last_action[i]]


def ansi_frame(state: FrameState) -> str:
    """A text frame: the step, one line per drone (queue, battery, link, last action), then edge and cloud."""
    s = state
    rows = [f"t={s.t}/{s.max_steps} network_model={s.network_model} processed={s.done} lost={s.lost} of {s.total}"]
    width = max(len(a) for a in s.agents)
    for i, a in enumerate(s.agents):
        link = (f"bw={s.bandwidth_mbps[i]:6.2f} Mbit/s lat={s.latency_ms[i]:6.0f} ms loss={s.loss[i]:.3f} "
                f"{'up' if s.connected[i] else 'DOWN'}")
        rows.append(
            f"{a:<{width}}: queue={s.queue[i]:<2d} pending={s.pending[i]:<2d} uploads={s.uploads[i]} "
            f"battery={s.battery[i]:.3f} load={s.load_mb[i]:.1f} MB | {link} | last={_action_name(s, i)}"
        )
    rows.append(
        f"edge: uploads={s.edge_uploads} jobs={s.edge_jobs} load={s.edge_load_mb:.1f} MB | "
        f"cloud: uploads={s.cloud_uploads} jobs={s.cloud_jobs} load={s.cloud_load_mb:.1f} MB"
    )
    return "\n".join(rows)


class FrameRenderer:
    """Draws :class:`FrameState` s into ``(H, W, 3)`` uint8 arrays with one figure: the static parts
    (field, strips, paths, station, axes) are drawn once per fleet and kept as a background; each frame
    restores it and draws only what moves (links, drones, bars, texts), which costs less than drawing the whole frame."""

    def __init__(self) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        w, h = FRAME_SIZE_PX
        self.fig = Figure(figsize=(w / _DPI, h / _DPI), dpi=_DPI)
        self.canvas = FigureCanvasAgg(self.fig)
        self._key: tuple | None = None
        self._art: dict[str, Any] = {}
        self._dynamic: list[Any] = []
        self._background: Any = None

    def _setup(self, s: FrameState) -> None:
        from matplotlib import colormaps
        from matplotlib.cm import ScalarMappable
        from matplotlib.collections import LineCollection
        from matplotlib.colors import Normalize

        fig = self.fig
        fig.clear()
        n = len(s.agents)
        grid = fig.add_gridspec(2, 2, width_ratios=(1.15, 1.0), height_ratios=(2.2, 1.0), left=0.06, right=0.98,
                                bottom=0.08, top=0.9, wspace=0.32, hspace=0.45)
        field = fig.add_subplot(grid[:, 0])
        drones = fig.add_subplot(grid[0, 1])
        nodes = fig.add_subplot(grid[1, 1])
        (fw, fl), (gx, gy) = s.field_m, s.station_m
        strip = fw / n
        for i in range(n):
            field.axvspan(i * strip, (i + 1) * strip, color="0.93" if i % 2 else "0.86", lw=0)
            field.plot(s.paths_m[i, :, 0], s.paths_m[i, :, 1], color="0.6", lw=0.6)
        field.plot([gx], [gy], marker="^", ms=11, color="tab:red", clip_on=False, zorder=5)
        field.annotate("ground station (edge)", (gx, gy), xytext=(6, -12), textcoords="offset points", fontsize=7,
                       annotation_clip=False)
        pad = 0.05 * max(fw, fl)
        field.set_xlim(min(0.0, gx) - pad, max(fw, gx) + pad)
        field.set_ylim(min(0.0, gy) - pad, max(fl, gy) + pad)
        field.set_aspect("equal")
        field.tick_params(labelsize=7)
        field.set_xlabel("x (m)", fontsize=7)
        field.set_ylabel("y (m)", fontsize=7)
        self._norm = Normalize(0.0, BANDWIDTH_SCALE_MBPS)
        self._cmap = colormaps["viridis"]
        links = LineCollection([np.zeros((2, 2))] * n, linewidths=1.4, zorder=3, animated=True)
        field.add_collection(links)
        dots = field.scatter(s.positions_m[:, 0], s.positions_m[:, 1], s=28 if n <= 8 else 10, zorder=4,
                             c=["tab:blue" if a.startswith("MPD") else "tab:orange" for a in s.agents],
                             edgecolors="k", linewidths=0.5, animated=True)
        labels = [field.annotate(a, tuple(s.positions_m[i]), xytext=(3, 3), textcoords="offset points", fontsize=6,
                                 animated=True) for i, a in enumerate(s.agents)] if n <= 8 else []
        cb = fig.colorbar(ScalarMappable(self._norm, self._cmap), ax=field, fraction=0.04, pad=0.02)
        cb.set_label("link bandwidth (Mbit/s); grey dashed: down", fontsize=7)
        cb.ax.tick_params(labelsize=6)

        y = np.arange(n)
        queue_bars = drones.barh(y, np.zeros(n), color="tab:purple", height=0.7)
        drones.set_yticks(y, s.agents, fontsize=6 if n <= 8 else 4)
        drones.invert_yaxis()
        drones.set_xlim(0, s.queue_max * 1.6)
        drones.tick_params(axis="x", labelsize=6)
        drones.set_title("queue (chunks); battery, last action", fontsize=8)
        notes = [drones.text(0, i, "", fontsize=6 if n <= 8 else 3.5, va="center", animated=True) for i in range(n)]

        up = nodes.barh([0, 1], [0, 0], color="tab:cyan", height=0.6, label="uploads in flight")
        jobs = nodes.barh([0, 1], [0, 0], color="tab:gray", height=0.6, label="compute jobs")
        self._node_max = max(8.0, 4.0 * n)
        nodes.set_yticks([0, 1], ["edge", "cloud"], fontsize=7)
        nodes.invert_yaxis()
        nodes.set_xlim(0, self._node_max * 1.25)
        nodes.tick_params(axis="x", labelsize=6)
        nodes.legend(fontsize=6, loc="lower right")
        nodes.set_title("edge and cloud", fontsize=8)
        counts = [nodes.text(0, k, "", fontsize=6, va="center", animated=True) for k in range(2)]
        title = fig.text(0.5, 0.96, "", fontsize=9, ha="center", va="center", animated=True)
        bars = [*queue_bars, *up, *jobs]
        for b in bars:
            b.set_animated(True)
        self._art = dict(links=links, dots=dots, labels=labels, queue=queue_bars, notes=notes, up=up, jobs=jobs,
                         counts=counts, title=title)
        self._dynamic = [links, dots, *labels, *bars, *notes, *counts, title]
        self.canvas.draw()  # the static parts only: the animated artists are skipped
        self._background = self.canvas.copy_from_bbox(fig.bbox)

    def rgb(self, s: FrameState) -> np.ndarray:
        """The frame of ``s``: an ``(H, W, 3)`` uint8 array."""
        key = (s.agents, s.field_m, s.station_m, s.queue_max)
        if self._key != key:
            self._setup(s)
            self._key = key
        art = self._art
        seg = np.empty((len(s.agents), 2, 2))
        seg[:, 0] = s.positions_m
        seg[:, 1] = s.station_m
        colors = self._cmap(self._norm(np.minimum(s.bandwidth_mbps, BANDWIDTH_SCALE_MBPS)))
        colors[~s.connected] = (0.55, 0.55, 0.55, 0.8)
        art["links"].set_segments(seg)
        art["links"].set_color(colors)
        art["links"].set_linestyles(["solid" if c else (0, (2, 2)) for c in s.connected])
        art["dots"].set_offsets(s.positions_m)
        for i, lab in enumerate(art["labels"]):
            lab.xy = tuple(s.positions_m[i])
        for i, (bar, note) in enumerate(zip(art["queue"], art["notes"])):
            q = float(min(s.queue[i], s.queue_max))
            bar.set_width(q)
            note.set_position((q + 0.15, i))
            note.set_text(f"{s.queue[i]} | {s.battery[i]:.2f} {_action_name(s, i)}")
        ups, jobs = (s.edge_uploads, s.cloud_uploads), (s.edge_jobs, s.cloud_jobs)
        for k in range(2):
            u = min(float(ups[k]), self._node_max)
            j = min(float(jobs[k]), self._node_max - u)
            art["up"][k].set_width(u)
            art["jobs"][k].set_x(u)
            art["jobs"][k].set_width(j)
            art["counts"][k].set_position((u + j + 0.2, k))
            art["counts"][k].set_text(f"{ups[k]} up, {jobs[k]} jobs")
        art["title"].set_text(
            f"FieldVision t={s.t}/{s.max_steps}  network_model={s.network_model}  "
            f"processed {s.done}, lost {s.lost} of {s.total} chunks"
        )
        self.canvas.restore_region(self._background)
        for a in self._dynamic:
            self.fig.draw_artist(a)
        buf = np.asarray(self.canvas.buffer_rgba())
        return np.array(buf[:, :, :3])
