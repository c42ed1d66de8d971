"""A top view of a flight (matplotlib, the optional extra ``plot``, imported only when a plot is drawn).

Static obstacles (hidden ones hatched), the dynamic obstacles' tracks, the reference commands (the cell
centres the UAV actions named), the UAV's trajectory and where it ended. Drawn with matplotlib's Agg
canvas directly, so no GUI backend and no global pyplot state is involved.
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
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    world = result.world
    if world is None:
        raise BPError("plot_mission needs the result of a flight (its world is missing)")
    c = world.cell_size
    nx, ny = world.shape[0], world.shape[1]
    occupied = world.occupied if world.dims == 2 else world.occupied.any(axis=2)
    fig = Figure(figsize=(max(4.0, nx * 0.6), max(3.5, ny * 0.6)))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for x, y in np.argwhere(occupied):
        hidden = any(h[:2] == (x, y) for h in world.hidden)
        ax.add_patch(Rectangle((x * c, y * c), c, c, facecolor="0.75" if hidden else "0.35",
                               hatch="//" if hidden else None, edgecolor="0.2", linewidth=0.3))
    plan = world.plan
    for cell, marker, label in ((plan.flight_start, "s", "start"), (plan.flight_goal, "*", "goal")):
        p = world.centre(cell)
        ax.plot(p[0], p[1], marker, color="tab:green", markersize=12, label=label, zorder=3)
    for k, track in enumerate(result.obstacle_tracks):
        if len(track):
            ax.plot(track[:, 0], track[:, 1], color="tab:red", alpha=0.6, linewidth=1.5,
                    label="dynamic obstacles" if k == 0 else None)
            ax.plot(track[-1, 0], track[-1, 1], "o", color="tab:red", markersize=8, alpha=0.8)
    refs = np.array([r[2] for r in result.references if r[2] is not None])
    if len(refs):
        ax.plot(refs[:, 0], refs[:, 1], "--", color="tab:blue", alpha=0.5, linewidth=1)
        ax.plot(refs[:, 0], refs[:, 1], "+", color="tab:blue", markersize=9, label="reference commands")
    if len(result.trajectory):
        traj = result.trajectory
        ax.plot(traj[:, 0], traj[:, 1], color="black", linewidth=1.8, label="UAV")
        ax.plot(traj[-1, 0], traj[-1, 1], "X", color="black", markersize=11, label="final position", zorder=4)
    ax.set_xlim(0, nx * c)
    ax.set_ylim(ny * c, 0)  # rows grow downwards, as in the map
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    reason = textwrap.shorten(result.reason, 160, placeholder=" ...")
    ax.set_title(f"{Path(result.model).name}, seed {result.seed}: {result.outcome}\n" +
                 "\n".join(textwrap.wrap(reason, 80)), fontsize=8)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=120)
