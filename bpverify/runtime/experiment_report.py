"""What ``bpverify experiment`` writes for people: the text table, the markdown report laid out like the
seed's Tables 1 and 2, and the plots (histograms, sample trajectories; matplotlib, the ``plot`` extra)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .experiment import TABLE1

__all__ = ["format_markdown", "format_text", "write_plots"]


def _m(stat: dict | None, unit: str = "", digits: int = 2) -> str:
    if not stat:
        return "—"
    ci = stat.get("ci95")
    spread = f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else ""
    return f"{stat['mean']:.{digits}f}{unit}{spread}"


def _share(k: int, n: int, ci: list | tuple | None) -> str:
    return f"{k}/{n}" + (f" [{100 * ci[0]:.1f}–{100 * ci[1]:.1f} %]" if ci else "")


def format_text(report: dict) -> str:
    """The arms side by side, one line each, then the tests."""
    lines = [f"{report['model']}: {report['runs']} scenarios (seed {report['seed']}), {report['faults']} faults, "
             f"{report['perception']} perception; "
             f"{report['scenarios']['verified']} of {report['runs']} verified before the bp arm flew",
             f"{'arm':<22}{'goal':>14}{'landed':>7}{'coll.':>6}{'fail-safe':>10}{'timeout':>8}{'unverif.':>9}"
             f"{'nav time (s)':>15}{'odometry (m)':>14}{'path ratio':>11}"]
    for a in report["arms"]:
        nav, odo, ratio = a["navigation_time"], a["odometry"], a["path_ratio"]
        lines.append(f"{a['name']:<22}{a['reached_goal']:>7}/{a['runs']:<6}{a['landed']:>7}{a['collisions']:>6}"
                     f"{a['failsafe']:>10}{a['timeouts']:>8}{a['unverified']:>9}"
                     f"{nav['mean'] if nav else float('nan'):>15.2f}{odo['mean'] if odo else float('nan'):>14.2f}"
                     f"{ratio['mean'] if ratio else float('nan'):>11.3f}")
    t = report["tests"]
    if "fisher_goal" in t:
        lines.append(f"reaching the goal, bp vs conventional: Fisher's exact p = {t['fisher_goal']['p']:.4g}")
    for key in ("navigation_time", "odometry"):
        if f"mannwhitney_{key}" in t:
            lines.append(f"{key.replace('_', ' ')}, bp vs conventional: Mann-Whitney p = "
                         f"{t[f'mannwhitney_{key}']['p']:.4g}")
    return "\n".join(lines)


def format_markdown(report: dict, command: str) -> str:
    """The report: how it was made, Table 1 when flown, Table 2 (the arms), the tests, the scenarios."""
    arms = {a["name"]: a for a in report["arms"]}
    s = report["scenarios"]
    out = [f"# Experiment: {report['runs']} scenarios, {report['faults']} faults, {report['perception']} perception",
           "",
           f"Made with `{command}` (bpverify {report['version']}), {report['seconds']:.0f} s on "
           f"{report['jobs']} {report['engine']} worker(s).", "",
           f"Scenarios: {s['count']} ({', '.join(f'{v} {k}' for k, v in sorted(s['sources'].items()))}; "
           f"{s['dims'].get('3', 0)} in 3D), {s['patrols']} patrols, {s['roamers']} roamers and {s['hidden']} hidden "
           f"obstacles in all; {s['verified']} of {s['count']} verified before the bp arm flew "
           f"(check {_m(arms['bp']['check_seconds'], ' s') if 'bp' in arms else '—'} each).", ""]
    if all(name in arms for name in TABLE1):
        out += ["## Table 1: feasibility", "",
                "| | with obstacles | without obstacles |", "|---|---|---|"]
        for nav, label in ((True, "with the navigation b-threads"), (False, "without them")):
            cells = []
            for obstacles in (True, False):
                a = arms[("nav" if nav else "no nav") + ("+obstacles" if obstacles else ", no obstacles")]
                cells.append(f"{a['reached_goal']}/{a['runs']} at the goal, {a['collisions']} collisions")
            out.append(f"| {label} | {cells[0]} | {cells[1]} |")
        out.append("")
    table = [a for a in ("bp", "conventional") if a in arms]
    if table:
        out += ["## Table 2: the BP method against the conventional navigator", "",
                "Means with 95 % intervals; times, odometry and path ratio over the runs that reached the goal.", "",
                "| | " + " | ".join(table) + " |", "|---|" + "---|" * len(table)]
        rows = [("reached the goal", lambda a: _share(a["reached_goal"], a["runs"], a["goal_ci95"])),
                ("collisions", lambda a: _share(a["collisions"], a["runs"], a["collision_ci95"])),
                ("landed elsewhere", lambda a: str(a["landed"])), ("fail-safe", lambda a: str(a["failsafe"])),
                ("timeouts", lambda a: str(a["timeouts"])),
                ("not flown (check failed)", lambda a: str(a["unverified"])),
                ("navigation time", lambda a: _m(a["navigation_time"], " s")),
                ("simulated time", lambda a: _m(a["sim_time"], " s")),
                ("navigation logic CPU", lambda a: _m(a["logic_seconds"], " s", 4)),
                ("odometry", lambda a: _m(a["odometry"], " m")),
                ("path length / optimal", lambda a: _m(a["path_ratio"], "", 3)),
                ("minimum clearance", lambda a: _m(a["min_clearance"], " m", 3)),
                ("replans", lambda a: _m(a["replans"])), ("monitor alarms", lambda a: _m(a["alarms"]))]
        out += [f"| {label} | " + " | ".join(f(arms[a]) for a in table) + " |" for label, f in rows]
        out.append("")
    t = report["tests"]
    if t:
        out += ["## Tests", ""]
        if "fisher_goal" in t:
            f = t["fisher_goal"]
            out.append(f"- Reaching the goal: Fisher's exact test, bp {f['bp'][0]}/{f['bp'][1]} against conventional "
                       f"{f['conventional'][0]}/{f['conventional'][1]}: p = {f['p']:.4g}.")
        for key in ("navigation_time", "odometry"):
            if (m := t.get(f"mannwhitney_{key}")) is not None:
                out.append(f"- {key.replace('_', ' ').capitalize()}: Mann-Whitney U = {m['u']:.0f} "
                           f"(n = {m['n'][0]}, {m['n'][1]}), two-sided p = {m['p']:.4g}.")
        out.append("")
    return "\n".join(out)


def write_plots(rows: list[dict], folder: Path) -> list[Path]:
    """histograms.png (navigation time and odometry per arm) and trajectories.png (sample maps with the
    bp arm's true paths); nothing without matplotlib. The files written."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return []
    arms = sorted({r["arm"] for r in rows}, key=[r["arm"] for r in rows].index)
    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    for ax, key, unit in zip(fig.subplots(1, 2), ("navigation_time", "odometry"), ("s", "m"), strict=True):
        for arm in arms:
            xs = [r[key] for r in rows if r["arm"] == arm and r["outcome"] == "reached_goal" and r.get(key)]
            if xs:
                ax.hist(xs, bins=20, alpha=0.5, label=f"{arm} (n={len(xs)})")
        ax.set_xlabel(f"{key.replace('_', ' ')} ({unit})")
        ax.set_ylabel("runs")
        ax.legend()
    fig.tight_layout()
    written = [folder / "histograms.png"]
    fig.savefig(written[0], dpi=100)
    sample = [r for r in rows if r["arm"] == "bp" and r.get("trajectory")][:12]
    if sample:
        fig = Figure(figsize=(12, 9))
        FigureCanvasAgg(fig)
        axes = fig.subplots(3, 4).ravel()
        for ax in axes[len(sample):]:
            ax.axis("off")
        for ax, r in zip(axes, sample, strict=False):
            occ = np.zeros(r["scenario"]["shape"][:2], dtype=bool)
            for c in r["occupied"]:
                occ[c[0], c[1]] = True
            ax.imshow(occ.T, origin="lower", cmap="Greys", extent=(0, occ.shape[0], 0, occ.shape[1]))
            path = np.asarray(r["trajectory"])
            ax.plot(path[:, 0], path[:, 1], "b-", lw=1)
            g, st = r["scenario"]["goal"], r["scenario"]["start"]
            ax.plot(st[0] + 0.5, st[1] + 0.5, "bo", ms=5)
            ax.plot(g[0] + 0.5, g[1] + 0.5, "g*", ms=10)
            ax.set_title(f"scenario {r['scenario_index']}: {r['outcome']}", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
        fig.tight_layout()
        written.append(folder / "trajectories.png")
        fig.savefig(written[-1], dpi=90)
    return written
