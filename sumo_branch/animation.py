"""Movies of an episode's tree: one frame per planning cycle (matplotlib).

Each frame shows, beside each other,

- the **s–t view**: the AV's (solid) and the HV's (dashed) predicted positions
  ``xi = s - s_conflict`` [m] over time for every branch of that cycle's plan, coloured by
  branch, as thick as the branch's probability, over the executed trajectories (black:
  AV, dark red: HV; faint ahead of the cycle's time);
- the **top-down view**: the network's lanes from their shapes, the vehicles where they
  are, and the same branches drawn on the roads
  (:func:`sumo_branch.sumo.drawing.tree_drawing`); the view follows them.

The title names the cycle's time, the mode belief and each branch's order. GIFs are
written with Pillow (a matplotlib dependency), MP4s with ffmpeg, which must be installed.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .palette import AV_RGB, HV_RGB, branch_hex, line_width
from .recorded import RecordedEpisode
from .sumo.drawing import Scene, belief_text, tree_drawing
from .sumo.geometry import network_shapes

#: Frame rate [1/s] by default: one planning cycle (0.2 s) per frame is real time.
DEFAULT_FPS = 5.0

#: Frame size by default [px].
DEFAULT_SIZE = (1200, 520)

_DPI = 100

#: Sideways spacing of the branches on the top-down view [m] (wider than in sumo-gui,
#: whose view is closer).
MAP_SPACING_M = 1.2

#: Narrowest top-down view [m].
MAP_MIN_WIDTH_M = 80.0


class AnimationError(RuntimeError):
    """The movie cannot be written (unknown format, no ffmpeg for MP4)."""


def writer_for(path: Path, fps: float) -> Any:
    """The matplotlib writer for ``path``'s suffix.

    Raises:
        AnimationError: neither ``.gif`` nor ``.mp4``, or ``.mp4`` without ffmpeg.
    """
    from matplotlib import animation

    suffix = path.suffix.lower()
    if suffix == ".gif":
        return animation.PillowWriter(fps=fps)
    if suffix == ".mp4":
        if shutil.which("ffmpeg") is None and not animation.writers.is_available("ffmpeg"):
            raise AnimationError(
                "an MP4 needs ffmpeg on the PATH, and there is none: install it "
                "(Debian/Ubuntu: apt-get install ffmpeg; conda: conda install ffmpeg), "
                "or write a .gif"
            )
        return animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
    raise AnimationError(f"{path}: write a .gif or an .mp4 (got {suffix or 'no suffix'!r})")


def _rgb01(rgb: Sequence[int]) -> tuple[float, ...]:
    return tuple(c / 255.0 for c in rgb)


def _lane_polygon(shape: Sequence[tuple[float, float]], width_m: float) -> np.ndarray:
    """A lane as a polygon: its centreline shifted by half its width to both sides."""
    xy = np.asarray(shape, dtype=float)
    if len(xy) < 2:
        return np.empty((0, 2))
    tangent = np.gradient(xy, axis=0)
    norm = np.hypot(tangent[:, 0], tangent[:, 1])
    norm[norm == 0.0] = 1.0
    normal = np.column_stack([-tangent[:, 1] / norm, tangent[:, 0] / norm]) * (width_m / 2.0)
    return np.vstack([xy + normal, (xy - normal)[::-1]])


class _Frames:
    """The figure and the per-frame drawing of one episode."""

    def __init__(self, episode: RecordedEpisode, size_px: tuple[int, int]) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.collections import PolyCollection

        self.episode = episode
        self.scene = Scene.from_header(episode.header)
        header = episode.header
        records = episode.records
        self.t = records["t_s"].to_numpy(float)
        self.ego_xi = records["ego_xi_m"].to_numpy(float)
        self.human_xi = records["human_xi_m"].to_numpy(float)
        self.has_human = self.scene.human_route is not None and bool(
            np.isfinite(self.human_xi).any()
        )
        width, height = size_px
        self.fig, (self.ax_st, self.ax_map) = plt.subplots(
            1,
            2,
            figsize=(width / _DPI, height / _DPI),
            dpi=_DPI,
            gridspec_kw={"width_ratios": [1.0, 1.25]},
        )
        # s-t view: fixed limits over the whole episode.
        ends = [p.branches for _, p in episode.plans]
        t_max = max([self.t[-1], *(b.av.t_s[-1] for bs in ends for b in bs)])
        values = [self.ego_xi, self.human_xi[np.isfinite(self.human_xi)]]
        values += [b.av.xi_m for bs in ends for b in bs]
        values += [b.hv.xi_m for bs in ends for b in bs if b.hv is not None]
        xi_all = np.concatenate([np.atleast_1d(v) for v in values if np.size(v)])
        executed = np.concatenate([self.ego_xi, values[1]])
        lo = float(np.min(xi_all))
        first = [b.av.xi_m for b in ends[0]] + [b.hv.xi_m for b in ends[0] if b.hv is not None]
        reach = max([float(np.max(executed)), *(float(np.max(x)) for x in first)])
        hi = min(float(np.max(xi_all)), reach + 40.0)  # not the far ends of late plans
        pad = 0.05 * (hi - lo + 1.0)
        self.ax_st.set_xlim(0.0, t_max)
        self.ax_st.set_ylim(lo - pad, hi + pad)
        self.ax_st.axhline(0.0, color="0.5", lw=0.8, ls=":")
        self.ax_st.set_xlabel("time [s]")
        self.ax_st.set_ylabel("xi = s - s_conflict [m]")
        self.ax_st.grid(True, alpha=0.3)
        self.ax_st.set_title(
            "solid: AV plan, dashed: HV prediction, width: probability; black: driven",
            fontsize=8,
        )
        self.ax_st.plot(self.t, self.ego_xi, color="k", lw=0.8, alpha=0.2)
        if self.has_human:
            self.ax_st.plot(self.t, self.human_xi, color="darkred", lw=0.8, ls="--", alpha=0.2)
        # Top-down view: the lanes once.
        polygons = [
            _lane_polygon(shape, lane_width)
            for shape, lane_width, _ in network_shapes(self.scene.network_file)
        ]
        self.ax_map.add_collection(
            PolyCollection([p for p in polygons if len(p)], facecolors="0.25", edgecolors="0.25")
        )
        self.ax_map.set_aspect("equal", adjustable="box")
        self.ax_map.set_xlabel("x [m]")
        self.ax_map.set_ylabel("y [m]")
        self.ax_map.tick_params(labelsize=7)
        self.title = self.fig.suptitle("", fontsize=10)
        self.fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.93))
        box = self.ax_map.get_position(original=True)
        self.map_ratio = (box.height * height) / (box.width * width)  # h / w on screen
        self.dynamic: list[Any] = []
        name = header.get("scenario", "")
        self.prefix = f"{name}, {header.get('planner', '')}, seed {header.get('seed', '')}"

    def draw(self, index: int) -> list[Any]:
        """Draw frame ``index`` (the ``index``-th planning cycle)."""
        for artist in self.dynamic:
            artist.remove()
        self.dynamic = []
        t_s, plan = self.episode.plans[index]
        upto = self.t <= t_s + 1e-9
        st, top = self.ax_st, self.ax_map
        self.dynamic += st.plot(self.t[upto], self.ego_xi[upto], color="k", lw=1.5)
        if self.has_human:
            self.dynamic += st.plot(
                self.t[upto], self.human_xi[upto], color="darkred", lw=1.5, ls="--"
            )
        self.dynamic.append(st.axvline(t_s, color="0.4", lw=0.8))
        for j, branch in enumerate(plan.branches):
            colour = branch_hex(branch.policy, j)
            lw = line_width(branch.probability, 0.8, 4.0)
            self.dynamic += st.plot(branch.av.t_s, branch.av.xi_m, color=colour, lw=lw)
            if branch.hv is not None:
                self.dynamic += st.plot(branch.hv.t_s, branch.hv.xi_m, color=colour, lw=lw, ls="--")
        # Top-down: branches, then the vehicles where they are.
        drawing = tree_drawing(self.scene, t_s, plan, MAP_SPACING_M)
        for line in drawing.lines:
            lw = line_width(line.probability, 0.8, 3.0)
            self.dynamic += top.plot(
                line.xy[:, 0],
                line.xy[:, 1],
                color=_rgb01(line.rgb),
                lw=lw,
                ls="-" if line.vehicle == "av" else "--",
                solid_capstyle="butt",
            )
        dots = [m for m in drawing.marks if not m.text]
        if dots:
            self.dynamic.append(
                top.scatter(
                    [m.x_m for m in dots],
                    [m.y_m for m in dots],
                    s=6,
                    c=[_rgb01(m.rgb) for m in dots],
                    zorder=3,
                )
            )
        k = int(np.searchsorted(self.t, t_s - 1e-9))
        k = min(k, len(self.t) - 1)
        ego = self.scene.ego_xy([self.ego_xi[k]])[0]
        self.dynamic += top.plot(
            [ego[0]], [ego[1]], "s", ms=7, color=_rgb01(AV_RGB), mec="k", zorder=4
        )
        if self.has_human and np.isfinite(self.human_xi[k]):
            hv = self.scene.human_xy([self.human_xi[k]])[0]
            self.dynamic += top.plot(
                [hv[0]], [hv[1]], "s", ms=7, color=_rgb01(HV_RGB), mec="k", zorder=4
            )
        self._follow([ego, *(line.xy for line in drawing.lines)])
        orders = ", ".join(f"{b.policy}: AV {b.order}" for b in plan.branches if b.order != "none")
        belief = belief_text(plan, self.scene.decider)
        details = "; ".join(part for part in (belief, orders) if part)
        self.title.set_text(f"{self.prefix}, t = {t_s:.1f} s\n{details}")
        return self.dynamic

    def _follow(self, points: list[Any]) -> None:
        """The top-down view's camera: everything drawn in this frame, centred."""
        xy = np.vstack([np.atleast_2d(p) for p in points])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        centre = (lo + hi) / 2.0
        width = max(MAP_MIN_WIDTH_M, hi[0] - lo[0], (hi[1] - lo[1]) / self.map_ratio) * 1.15
        height = width * self.map_ratio
        self.ax_map.set_xlim(centre[0] - width / 2.0, centre[0] + width / 2.0)
        self.ax_map.set_ylim(centre[1] - height / 2.0, centre[1] + height / 2.0)


def animate(
    episode: RecordedEpisode,
    out: Path,
    *,
    fps: float = DEFAULT_FPS,
    size_px: tuple[int, int] = DEFAULT_SIZE,
    every: int = 1,
) -> int:
    """Write a movie of an episode: one frame per ``every``-th planning cycle.

    Args:
        episode: the recorded episode (:mod:`sumo_branch.recorded`).
        out: the movie (``.gif`` or ``.mp4``).
        fps: frames per second [1/s].
        size_px: frame ``(width, height)`` [px].
        every: draw every ``every``-th cycle (``>= 1``).

    Returns:
        The number of frames written.

    Raises:
        AnimationError: no plans, an unknown format, or MP4 without ffmpeg.
    """
    if not episode.plans:
        raise AnimationError(f"episode {episode.name} recorded no planning cycle")
    writer = writer_for(out, fps)
    import matplotlib.pyplot as plt

    frames = _Frames(episode, size_px)
    indices = list(range(0, len(episode.plans), max(1, every)))
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with writer.saving(frames.fig, str(out), _DPI):
            for index in indices:
                frames.draw(index)
                writer.grab_frame()
    finally:
        plt.close(frames.fig)
    return len(indices)


def still(episode: RecordedEpisode, out: Path, at_s: float, size_px: tuple[int, int]) -> Path:
    """One frame (the cycle nearest ``at_s`` [s]) as an image (e.g. ``.png``)."""
    import matplotlib.pyplot as plt

    times = np.array([t for t, _ in episode.plans])
    frames = _Frames(episode, size_px)
    try:
        frames.draw(int(np.argmin(np.abs(times - at_s))))
        out.parent.mkdir(parents=True, exist_ok=True)
        frames.fig.savefig(out, dpi=_DPI)
    finally:
        plt.close(frames.fig)
    return out
