"""Pictures and animations of recorded episodes (matplotlib, headless).

- :func:`plot_trajectory`: one PNG with the robot's path, every human's trail and the final scene.
- :func:`animate_trajectory`: GIF and/or MP4 (imageio-ffmpeg), one frame per step: humans as circles
  labelled with their identity (blue when observed, grey otherwise), the robot, its goal, trails and
  the sensor range. ``overlays`` draw extra per-step layers, e.g. a planner's plan or uncertainty disks.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from common import atomic_output  # noqa: E402

from .trajectory import Trajectory  # noqa: E402

ROBOT_COLOR = "#f5a623"
GOAL_COLOR = "#d0021b"
SEEN_COLOR = "#4a90e2"
UNSEEN_COLOR = "#b0b0b0"
TAKEOVER_COLOR = "#d0021b"
TRAIL_STEPS = 8

Overlay = Callable[[plt.Axes, Trajectory, int], list]
"""Draws step t's extra artists on the axes and returns them (removed before the next frame)."""


def _axes(traj: Trajectory, size: float = 6.4):
    fig, ax = plt.subplots(figsize=(size, size), dpi=100)
    everything = np.concatenate([traj.robot_pos, traj.human_pos.reshape(-1, 2), traj.goal[None]])
    reach = float(max(traj.human_radius.max(initial=0.0), traj.robot_radius)) + 0.3  # every agent whole
    lo, hi = everything.min(axis=0) - reach, everything.max(axis=0) + reach
    half = max(hi - lo) / 2
    centre = (hi + lo) / 2
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.tight_layout()
    fig.subplots_adjust(top=0.9)  # room for a two-line title
    return fig, ax


def _title(traj: Trajectory, t: int, label: str) -> str:
    """The frame's title: time, step and, once reached, the outcome (never given away earlier); under a
    fallback, who drives."""
    head = f"{label}\n" if label else ""
    state = traj.outcome if t == traj.steps else "running"
    driver = ""
    intervened = traj.extras.get("intervened")
    if intervened is not None and t < len(intervened):
        driver = "   driving: MPC (fallback)" if bool(intervened[t]) else "   driving: policy"
    return f"{head}t = {t * traj.dt:5.2f} s   step {t}/{traj.steps}   {state}{driver}"


def _legend(ax: plt.Axes, traj: Trajectory, sensor_range: float | None, animated: bool) -> None:
    """One legend for every layer drawn, on every frame."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Patch(color=SEEN_COLOR, label="person, observed"),
        Patch(color=UNSEEN_COLOR, label="person, unseen"),
        Patch(color=ROBOT_COLOR, label="robot"),
        Line2D([], [], color=ROBOT_COLOR, lw=2, label="robot path"),
        Line2D([], [], color=ROBOT_COLOR, ls="--", marker="o", fillstyle="none", lw=0, label="start"),
        Line2D([], [], color=GOAL_COLOR, marker="*", ms=10, lw=0, label="goal"),
    ]
    if animated and sensor_range is not None:
        handles.append(Line2D([], [], color=UNSEEN_COLOR, ls=":", label=f"sensing range ({sensor_range:g} m)"))
    if animated and "disk_centers" in traj.extras:
        handles.append(Patch(color=DISK_COLOR, alpha=0.3, label="DtACI disks (predicted, +radius)"))
    if animated and "plan" in traj.extras:
        handles.append(Line2D([], [], color=PLAN_COLOR, marker=".", label="MPC plan"))
    if animated and "intervened" in traj.extras:
        handles.append(Patch(facecolor=ROBOT_COLOR, edgecolor=TAKEOVER_COLOR, lw=2, label="MPC driving (fallback)"))
    ax.legend(handles=handles, loc="upper right", fontsize=6, framealpha=0.85)


def plot_trajectory(traj: Trajectory, path: str | Path, label: str = "") -> None:
    """Save a PNG of the whole episode."""
    fig, ax = _axes(traj)
    H = traj.human_pos.shape[1]
    for h in range(H):
        # split the slot's trail wherever a new person took it over
        ids = traj.human_id[:, h]
        cuts = np.flatnonzero(np.diff(ids)) + 1
        for segment in np.split(np.arange(len(ids)), cuts):
            ax.plot(*traj.human_pos[segment, h].T, color=SEEN_COLOR, alpha=0.35, lw=1)
    T = traj.steps
    for h in range(H):
        color = SEEN_COLOR if traj.human_visible[T, h] else UNSEEN_COLOR
        ax.add_patch(Circle(traj.human_pos[T, h], traj.human_radius[T, h], color=color, alpha=0.8))
        ax.text(*traj.human_pos[T, h], str(traj.human_id[T, h]), ha="center", va="center", fontsize=6)
    ax.plot(*traj.robot_pos.T, color=ROBOT_COLOR, lw=2, label="robot path")
    ax.add_patch(Circle(traj.robot_pos[0], traj.robot_radius, fill=False, color=ROBOT_COLOR, ls="--"))
    ax.add_patch(Circle(traj.robot_pos[T], traj.robot_radius, color=ROBOT_COLOR))
    ax.plot(*traj.goal, marker="*", color=GOAL_COLOR, ms=16, ls="none", label="goal")
    _legend(ax, traj, None, animated=False)
    ax.set_title(_title(traj, T, label), fontsize=9)
    _save_figure(fig, Path(path))


def _save_figure(fig, path: Path) -> None:
    try:
        with atomic_output(path) as tmp:
            fig.savefig(tmp)
    finally:
        plt.close(fig)


def render_frames(
    traj: Trajectory,
    label: str = "",
    overlays: tuple[Overlay, ...] = (),
    sensor_range: float | None = 5.0,
    stride: int = 1,
):
    """Yield one RGB frame (uint8 array) per ``stride`` recorded states (the last state always)."""
    fig, ax = _axes(traj)
    H = traj.human_pos.shape[1]
    humans = [ax.add_patch(Circle((0, 0), 0.3, alpha=0.85)) for _ in range(H)]
    labels = [ax.text(0, 0, "", ha="center", va="center", fontsize=6) for _ in range(H)]
    trails = [ax.plot([], [], color=SEEN_COLOR, alpha=0.4, lw=1)[0] for _ in range(H)]
    (robot_path,) = ax.plot([], [], color=ROBOT_COLOR, lw=2)
    robot = ax.add_patch(
        Circle((0, 0), traj.robot_radius, facecolor=ROBOT_COLOR, edgecolor=ROBOT_COLOR, lw=2, zorder=5)
    )
    ax.add_patch(Circle(traj.robot_pos[0], traj.robot_radius, fill=False, color=ROBOT_COLOR, ls="--"))
    intervened = traj.extras.get("intervened")
    sensor = None
    if sensor_range is not None:
        sensor = ax.add_patch(Circle((0, 0), sensor_range + traj.robot_radius, fill=False, color=UNSEEN_COLOR, ls=":"))
    ax.plot(*traj.goal, marker="*", color=GOAL_COLOR, ms=16, ls="none")
    _legend(ax, traj, sensor_range, animated=True)
    title = ax.set_title("", fontsize=9)
    extra: list = []
    try:
        steps = sorted(set(range(0, traj.steps + 1, stride)) | {traj.steps})
        for t in steps:
            for artist in extra:
                artist.remove()
            extra = [a for overlay in overlays for a in overlay(ax, traj, t)]
            for h in range(H):
                humans[h].center = traj.human_pos[t, h]
                humans[h].set_radius(traj.human_radius[t, h])
                humans[h].set_color(SEEN_COLOR if traj.human_visible[t, h] else UNSEEN_COLOR)
                labels[h].set_position(traj.human_pos[t, h])
                labels[h].set_text(str(traj.human_id[t, h]))
                lo = max(0, t - TRAIL_STEPS)
                same = traj.human_id[lo : t + 1, h] == traj.human_id[t, h]
                trails[h].set_data(*traj.human_pos[lo : t + 1, h][same].T)
            robot.center = traj.robot_pos[t]
            driving = intervened is not None and t < len(intervened) and bool(intervened[t])
            robot.set_edgecolor(TAKEOVER_COLOR if driving else ROBOT_COLOR)
            if sensor is not None:
                sensor.center = traj.robot_pos[t]
            robot_path.set_data(*traj.robot_pos[: t + 1].T)
            title.set_text(_title(traj, t, label))
            fig.canvas.draw()
            yield np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    finally:
        plt.close(fig)


def animate_trajectory(
    traj: Trajectory,
    gif_path: str | Path | None = None,
    mp4_path: str | Path | None = None,
    fps: float | None = None,
    label: str = "",
    overlays: tuple[Overlay, ...] = (),
    stride: int = 1,
    colors: int = 32,
    sensor_range: float | None = 5.0,
) -> None:
    """Write the episode as a GIF and/or an MP4, each atomically. Real time by default (``fps`` = 1 / dt
    per ``stride`` steps); GIF size: ``stride`` (keep every k-th state) and ``colors`` (palette size)."""
    import imageio.v2 as imageio

    if stride < 1 or not 2 <= colors <= 256:
        raise ValueError(f"stride must be >= 1 and colors in [2, 256], got {stride!r}, {colors!r}")
    fps = fps or 1.0 / (traj.dt * stride)
    targets = [Path(p) for p in (gif_path, mp4_path) if p is not None]
    if not targets:
        raise ValueError("animate_trajectory needs gif_path or mp4_path")
    with contextlib.ExitStack() as stack:  # every file renamed into place only if all were written
        writers = []
        for target in targets:
            tmp = stack.enter_context(atomic_output(target))
            if target.suffix.lower() == ".gif":
                writer = imageio.get_writer(
                    tmp, mode="I", duration=1.0 / fps, loop=0, palettesize=colors, subrectangles=True
                )
            else:
                writer = imageio.get_writer(
                    tmp, fps=fps, codec="libx264", macro_block_size=16, quality=7, ffmpeg_log_level="error"
                )
            writers.append(stack.enter_context(contextlib.closing(writer)))
        for frame in render_frames(traj, label, overlays, sensor_range=sensor_range, stride=stride):
            for writer in writers:
                writer.append_data(frame)


PLAN_COLOR = "#7ed321"
DISK_COLOR = "#9013fe"


def plan_overlay(ax: plt.Axes, traj: Trajectory, t: int) -> list:
    """The planner's planned positions at step t (``extras["plan"]``, (T, N, 2))."""
    plans = traj.extras.get("plan")
    if plans is None or t >= len(plans):
        return []
    path = np.vstack([traj.robot_pos[t], plans[t]])
    return ax.plot(*path.T, color=PLAN_COLOR, lw=1.5, marker=".", ms=4, zorder=6)


def disk_overlay(ax: plt.Axes, traj: Trajectory, t: int) -> list:
    """Uncertainty disks at step t: predicted positions (``extras["disk_centers"]`` (T, H, K, 2)) with
    radius human radius + DtACI radius (``disk_radii`` (T, H, K)) for the tracked humans (``disk_mask``)."""
    centers, radii = traj.extras.get("disk_centers"), traj.extras.get("disk_radii")
    mask = traj.extras.get("disk_mask")
    if centers is None or radii is None or t >= len(centers):
        return []
    artists = []
    K = centers.shape[2]
    for h in np.flatnonzero(mask[t]) if mask is not None else range(centers.shape[1]):
        for k in range(K):
            r = traj.human_radius[min(t + k + 1, traj.steps), h] + radii[t, h, k]
            artists.append(
                ax.add_patch(Circle(centers[t, h, k], r, color=DISK_COLOR, alpha=0.18 * (1 - k / (K + 1)), lw=0))
            )
    return artists


def planner_overlays(traj: Trajectory) -> tuple[Overlay, ...]:
    """The overlays the trajectory has data for."""
    overlays = []
    if "disk_centers" in traj.extras:
        overlays.append(disk_overlay)
    if "plan" in traj.extras:
        overlays.append(plan_overlay)
    return tuple(overlays)
