"""Paper-style figures: Fig. 2 panels, Fig. 3 W2 vs time, the MLP loss.

Plot functions take plain arrays (and a field with ``density`` / ``extent``, duck-typed) so the
in-process experiments and the networked mission draw the same figures. Matplotlib runs headless
(Agg) and is imported on first use: importing ``runs`` stays light for the agent.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .teammap import team_map

__all__ = ["fig_panels", "fig_w2", "fig_mlp_loss"]


def _plt():
    # Imported here, not at the top: matplotlib costs start-up time, and the agent imports
    # ``runs`` only to write its folder.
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
        pts, w = team_map(maps)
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
    if ax.get_legend_handles_labels()[0]:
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
