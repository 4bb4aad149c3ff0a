"""Mission report: paper-style figures (Fig. 2 panels, Fig. 3 W2 vs time, MLP loss) and a
one-page Markdown summary, drawn from a run folder (``comms.runfolder``).

Plot functions take plain arrays so the in-process experiments and the networked mission draw the
same figures. Matplotlib runs headless (Agg).
"""
from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

__all__ = ["fig_panels", "fig_w2", "fig_mlp_loss", "write_report", "team_map_arrays"]

log = logging.getLogger(__name__)


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path) -> Path:
    """Lay out, write (creating the folder) and close a figure."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    _plt().close(fig)
    return p


def team_map_arrays(maps: dict[int, tuple[np.ndarray, np.ndarray]]):
    pts = np.vstack([m[0] for m in maps.values()])
    w = np.concatenate([np.asarray(m[1], float) / max(float(np.sum(m[1])), 1e-300) for m in maps.values()])
    return pts, w / w.sum()


def _field_bg(ax, field):
    if field is None:
        return
    ax.imshow(field.density, origin="lower", extent=field.extent, cmap="Reds", alpha=0.85,
              interpolation="bilinear")


def fig_panels(path, field, prior_pts, prior_w, maps, trajectories, title: str = "",
               extent=None) -> Path:
    """Fig. 2 style: (a) GT + prior + starts, (b) GT + final samples + trajectories."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.3))
    ext = extent or (field.extent if field is not None else None)
    ax = axes[0]
    _field_bg(ax, field)
    if prior_pts is not None and len(prior_pts):
        w = np.asarray(prior_w, float)
        ax.scatter(prior_pts[:, 0], prior_pts[:, 1], s=4 + 1500 * w, c="tab:blue", alpha=0.7,
                   label="prior samples")
    trajectories = {s: t for s, t in trajectories.items() if len(t)}
    for sysid, tr in trajectories.items():
        ax.plot(tr[0, 0], tr[0, 1], "o", color="tab:orange", ms=7)
    ax.set_title("(a) ground truth, prior samples, start positions")
    ax = axes[1]
    _field_bg(ax, field)
    for sysid, tr in trajectories.items():
        ax.plot(tr[:, 0], tr[:, 1], lw=0.6, alpha=0.8)
        ax.plot(tr[0, 0], tr[0, 1], "o", color="tab:orange", ms=7)
        ax.plot(tr[-1, 0], tr[-1, 1], "s", color="m", ms=7)
    if maps:
        pts, w = team_map_arrays(maps)
        ax.scatter(pts[:, 0], pts[:, 1], s=2 + 4000 * w, c="tab:blue", alpha=0.55,
                   label="final team map")
    ax.set_title("(b) final samples and trajectories")
    for ax in axes:
        if ext:
            ax.set_xlim(ext[0], ext[1])
            ax.set_ylim(ext[2], ext[3])
        ax.set_xlabel("east x (m)")
        ax.set_ylabel("north y (m)")
        ax.set_aspect("equal")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def fig_w2(path, series: dict[str, tuple[list, list]], prior_level: float | None = None,
           floor: float | None = None, title: str = "W2 distance to the ground truth") -> Path:
    """Fig. 3 style: W2 vs time, one curve per series, the prior level and the floor."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    fixed = {"team map": ("tab:blue", "-"), "coverage": ("tab:gray", "--")}
    others = iter(["tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"] * 10)
    for name, (t, v) in sorted(series.items(), key=lambda kv: (kv[0] not in fixed, kv[0])):
        if len(t):
            thin = name.startswith("agent")
            color, ls = fixed[name] if name in fixed else (next(others), "-")
            ax.plot(t, v, lw=0.9 if thin else 1.8, alpha=0.75 if thin else 1.0, label=name, color=color, ls=ls)
    if prior_level is not None:
        ax.axhline(prior_level, color="tab:orange", ls="-", lw=1.5, label="static prior")
    if floor is not None:
        ax.axhline(floor, color="k", ls=":", lw=1.2, label=f"Lloyd floor ({floor:.1f} m)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("W2 (m)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title)
    return _save(fig, path)


def fig_mlp_loss(path, losses: dict[str, list]) -> Path | None:
    """Fig. 2(d) style: MLP-AdaptiveStd loss per online update, one curve per agent."""
    if not losses or not any(losses.values()):
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for name, pairs in losses.items():
        if pairs:
            arr = np.asarray(pairs, float)
            ax.plot(arr[:, 0], arr[:, 1], lw=0.8, label=name)
    ax.set_xlabel("control step")
    ax.set_ylabel("loss")
    ax.set_title("MLP-AdaptiveStd online loss")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _fmt(v, unit=" m"):
    return "n/a" if v is None else f"{v:.2f}{unit}"


_AGENT_IN_TEXT = re.compile(r"\bagent (\d+)\b")


def _group_events(events: list) -> list[dict]:
    """Merge events with the same text (e.g. one STATUSTEXT from five vehicles, repeated)."""
    groups: dict[tuple, dict] = {}
    for ev in events:
        if not isinstance(ev, dict):
            ev = {"text": str(ev)}
        text = str(ev.get("text", ""))
        m = _AGENT_IN_TEXT.search(text)
        src = str(ev.get("source", ""))
        if m and src in ("launcher", "operator"):       # "agent 3 paused ..." -> source "agent 3"
            src, text = f"agent {m.group(1)}", _AGENT_IN_TEXT.sub("agent", text, count=1)
            ev = {**ev, "text": f"[{ev.get('source')}] {text}", "source": src}
        key = (ev.get("text", ""), ev.get("level"), src.split(" ")[0])
        t = ev.get("sim_time_s")
        g = groups.get(key)
        if g is None:
            groups[key] = {"t": t, "t_last": t, "n": 1, "text": ev.get("text", ""), "level": ev.get("level"),
                           "src": [str(ev.get("source", ""))]}
        else:
            g["n"] += 1
            g["t_last"] = t
            if str(ev.get("source", "")) not in g["src"]:
                g["src"].append(str(ev.get("source", "")))
    out = list(groups.values())
    for g in out:
        kinds = {x.split(" ")[0] for x in g["src"]}
        if len(g["src"]) > 1 and len(kinds) == 1 and all(" " in x for x in g["src"]):
            ids = sorted(x.split(" ", 1)[1] for x in g["src"])
            g["sources"] = f"{kinds.pop()}s {', '.join(ids)}"
        else:
            g["sources"] = ", ".join(g["src"])
    return out


def write_report(run_dir, field=None, prior=None) -> Path:
    """Figures + ``report.md`` for one run folder; returns the report path."""
    from comms.runfolder import read_run
    run = read_run(run_dir)
    s = run.summary
    figs = Path(run.path) / "figures"
    title = f"{s.get('method', '?')} · seed {s.get('seed', '?')} · {len(run.maps)} agents"
    out = [fig_panels(figs / "panels.png", field, None if prior is None else prior.points_m,
                      None if prior is None else prior.weights, run.maps, run.trajectories, title)]
    ts = s.get("series", {})
    series = {}
    if ts.get("w2_map"):
        series["team map"] = (ts.get("t_s", []), ts["w2_map"])
    if ts.get("w2_coverage"):
        series["coverage"] = (ts.get("t_s", []), ts["w2_coverage"])
    for name, pts in (s.get("extras", {}).get("w2_agents_series") or {}).items():
        if pts:
            arr = np.asarray(pts, float).reshape(-1, 2)
            series[name] = (arr[:, 0].tolist(), arr[:, 1].tolist())
    out.append(fig_w2(figs / "w2.png", series, s.get("w2_prior"), s.get("w2_floor")))
    loss = fig_mlp_loss(figs / "mlp_loss.png", s.get("extras", {}).get("mlp_loss", {}))
    if loss:
        out.append(loss)
    lines = [f"# Mission report: {title}", "",
             "| figure of merit | value |", "|---|---|",
             f"| team-map W2 (final, 2 m grid) | {_fmt(s.get('w2_map_final'))} |",
             f"| coverage W2 (final) | {_fmt(s.get('w2_coverage_final'))} |",
             f"| prior W2 | {_fmt(s.get('w2_prior'))} |",
             f"| finite-sample floor (Lloyd, N_s points) | {_fmt(s.get('w2_floor'))} |"]
    if s.get("w2_map_final") and s.get("w2_floor"):
        lines.append(f"| W2 / floor | {s['w2_map_final'] / s['w2_floor']:.2f} |")
    for k, v in (s.get("timings") or {}).items():
        lines.append(f"| {k} | {v:.3g} |" if isinstance(v, (int, float)) else f"| {k} | {v} |")
    agents = s.get("w2_agents_final") or {}
    if agents:
        lines += ["", "| agent | final map W2 |", "|---|---|"]
        lines += [f"| {k} | {_fmt(v)} |" for k, v in agents.items()]
    ag = (s.get("extras") or {}).get("agents") or {}
    if ag and all(isinstance(v, dict) for v in ag.values()):
        lines += ["", "| agent process | exit code | steps done | sample sets merged |", "|---|---|---|---|"]
        for k, v in ag.items():
            lines.append(f"| {k} | {v.get('exit_code', '?')} | {v.get('steps_done', '?')} | {v.get('merges', '?')} |")
    faults = s.get("faults") or {}
    if faults:
        lines += ["", "## Fault injection", ""]
        lines += [f"- {k}: {v}" for k, v in faults.items()]
    events = s.get("events", [])
    if events:
        lines += ["", "## What happened", ""]
        groups = _group_events(events)
        for g in groups[:60]:
            t = g["t"]
            ts = f"t = {t:.1f} s" if isinstance(t, (int, float)) else "t = ?"
            if g["n"] > 1:
                ts += f" (first of {g['n']}, last t = {g['t_last']:.1f} s)" if isinstance(g["t_last"], (int, float)) \
                    else f" (x{g['n']})"
            lvl = f" ({g['level']})" if g["level"] not in (None, "info") else ""
            lines.append(f"- {ts} · {g['sources']}: {g['text']}{lvl}")
        if len(groups) > 60:
            lines.append(f"- ... {len(groups) - 60} more in summary.json (events)")
    lines += [""] + [f"![{p.stem}](figures/{p.name})" for p in out] + [""]
    rp = Path(run.path) / "report.md"
    rp.write_text("\n".join(lines))
    return rp
