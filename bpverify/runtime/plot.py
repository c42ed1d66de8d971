"""A top view of a flight (matplotlib, the optional extra ``plot``, imported only when a plot is drawn).

Static obstacles (hidden ones hatched), the dynamic obstacles' tracks, the reference commands (the cell
centres the UAV actions named), the UAV's trajectory coloured by time, where it ended (under the goal's
ring, which stays visible), the alarms (where the UAV was when each was raised) and a collision; below, the
distance from the UAV's centre to the nearest static cell and to each dynamic obstacle's centre over time,
the alarms' times marked, and the flight's minimum clearance between the bodies in the title. Drawn with
matplotlib's Agg canvas directly, so no GUI backend and no global pyplot state is involved.
"""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import numpy as np

from bpverify.errors import BPError

from .mission import MissionResult

__all__ = ["PlotUnavailable", "plot_mission", "require_matplotlib"]


class PlotUnavailable(BPError):
    """matplotlib is not installed."""


def require_matplotlib() -> None:
    """Raise `PlotUnavailable`, saying how to install it, unless matplotlib can be imported."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise PlotUnavailable("--plot needs matplotlib: pip install -e '.[plot]'") from None


def plot_mission(result: MissionResult, path: str | os.PathLike) -> None:
    """Draw `result` (a flight of `fly`) to the image file `path` (PNG, SVG, PDF: by its suffix)."""
    require_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    world = result.world
    if world is None:
        raise BPError("plot_mission needs the result of a flight (its world is missing)")
    c = world.cell_size
    nx, ny = world.shape[0], world.shape[1]
    occupied = world.occupied if world.dims == 2 else world.occupied.any(axis=2)
    fig = Figure(figsize=(max(5.0, nx * 0.6 + 1.5), max(3.5, ny * 0.6) + 2.2))
    FigureCanvasAgg(fig)
    ax, dist = fig.subplots(2, 1, gridspec_kw={"height_ratios": [max(3.0, ny * 0.6), 1.8]})
    for x, y in np.argwhere(occupied):
        hidden = any(h[:2] == (x, y) for h in world.hidden)
        ax.add_patch(Rectangle((x * c, y * c), c, c, facecolor="0.75" if hidden else "0.35",
                               hatch="//" if hidden else None, edgecolor="0.2", linewidth=0.3))
    for k, track in enumerate(result.obstacle_tracks):
        if len(track):
            ax.plot(track[:, 0], track[:, 1], color="tab:red", alpha=0.6, linewidth=1.5,
                    label="dynamic obstacles" if k == 0 else None)
            ax.plot(track[-1, 0], track[-1, 1], "o", color="tab:red", markersize=8, alpha=0.8)
    refs = np.array([r[2] for r in result.references if r[2] is not None])
    if len(refs):
        ax.plot(refs[:, 0], refs[:, 1], "--", color="tab:blue", alpha=0.5, linewidth=1)
        ax.plot(refs[:, 0], refs[:, 1], "+", color="tab:blue", markersize=9, label="reference commands")
    traj, times = result.trajectory, result.times
    if len(traj) > 1:
        segments = np.stack([traj[:-1, :2], traj[1:, :2]], axis=1)
        line = LineCollection(segments, cmap="viridis", linewidth=2.2, label="UAV (colour: time)")
        line.set_array(times[1:])
        ax.add_collection(line)
        fig.colorbar(line, ax=ax, label="time (s)", fraction=0.04, pad=0.02)
    if len(traj):
        ax.plot(traj[-1, 0], traj[-1, 1], "x", color="black", markersize=8, label="final position", zorder=4)
    plan = world.plan
    for cell, marker, label in ((plan.flight_start, "s", "start"), (plan.flight_goal, "o", "goal")):
        p = world.centre(cell)
        ax.plot(p[0], p[1], marker, markerfacecolor="none", markeredgecolor="tab:green", markeredgewidth=2.5,
                markersize=16, label=label, zorder=5)  # rings: what is under them stays visible
    for a in result.alarms:
        if len(traj):
            p = [np.interp(a.time, times, traj[:, i]) for i in (0, 1)]
            ax.plot(*p, "X", color="magenta", markersize=11, zorder=6,
                    label="alarm" if a is result.alarms[0] else None)
            ax.annotate(f"{a.kind} {a.time:.1f} s", p, xytext=(6, 6), textcoords="offset points", fontsize=7,
                        color="darkmagenta", zorder=6)
        dist.axvline(a.time, color="magenta", linewidth=1)
    if result.collision:
        q = result.collision["position"]
        ax.plot(q[0], q[1], "*", color="red", markeredgecolor="black", markersize=16, zorder=7, label="collision")
        dist.axvline(result.collision["time"], color="red", linewidth=1.5)
    ax.set_xlim(0, nx * c)
    ax.set_ylim(ny * c, 0)  # rows grow downwards, as in the map
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if len(traj):
        dist.plot(times, world.static_clearance(traj), color="0.35", label="nearest static cell")
        for k, track in enumerate(result.obstacle_tracks):
            if len(track):
                dist.plot(times, np.linalg.norm((traj - track)[:, :world.dims], axis=1), color="tab:red",
                          alpha=0.4 + 0.6 / (k + 1), label=f"obstacle {k}'s centre")
    dist.set_xlabel("time (s)")
    dist.set_ylabel("distance (m)")
    dist.set_ylim(bottom=0)
    dist.legend(fontsize=6, loc="upper right")
    reason = textwrap.shorten(result.reason, 160, placeholder=" ...")
    clear = "—" if result.min_clearance is None else f"{result.min_clearance:.3f} m"
    ax.set_title(f"{Path(result.model).name}, seed {result.seed}: {result.outcome} after {result.sim_time:.1f} s, "
                 f"min clearance {clear}\n" + "\n".join(textwrap.wrap(reason, 80)), fontsize=8)
    ax.legend(loc="upper left", bbox_to_anchor=(1.25, 1.0), fontsize=7)
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=120)
