"""The mission report: the figures and a one-page ``report.md`` drawn from a run folder.

``write_report(run_dir, field, prior)`` reads the folder (``runfolder.folder.read_run``), draws Fig. 2
panels, Fig. 3 W2 vs time and the MLP loss into ``figures/``, and writes ``report.md`` with the
figures of merit, timings, agents, faults and the grouped event log. W2 values come from the
summary: scoring against a truth is the writer's job (the ground station or the experiments);
``field`` and ``prior`` (objects with ``density``/``extent`` and ``points_m``/``weights``) are
only drawn.
"""
from __future__ import annotations

import re
import struct
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .figures import fig_mlp_loss, fig_panels, fig_w2
from .folder import read_run
from .summary import RunSummary

__all__ = ["write_report", "w2_curves", "tlog_segments", "TLOG_SEGMENT"]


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


TLOG_SEGMENT = re.compile(r"^mavlink(?:\.([1-9][0-9]*))?\.tlog$")
"""``mavlink.tlog`` then ``mavlink.1.tlog``, ``mavlink.2.tlog``, ...: one per ground-station start."""


def _tlog_times(data: bytes) -> tuple[list[float], int]:
    """Record timestamps (s) of a ``.tlog`` (8-byte big-endian µs + one MAVLink 1/2 frame each)
    and the number of trailing bytes that are not a whole record."""
    ts, off, n = [], 0, len(data)
    while off + 8 + 2 <= n:
        magic, ln = data[off + 8], data[off + 9]
        if magic == 0xFD:
            size = 12 + ln + (13 if off + 10 < n and data[off + 10] & 1 else 0)
        elif magic == 0xFE:
            size = 8 + ln
        else:
            break
        if off + 8 + size > n:
            break
        ts.append(struct.unpack_from(">Q", data, off)[0] / 1e6)
        off += 8 + size
    return ts, n - off


def tlog_segments(run_dir) -> list[dict]:
    """The ``.tlog`` segments of a run folder in writing order, each with its record count, first
    and last timestamp (Unix s) and trailing bytes that are not a whole record."""
    d = Path(run_dir)
    segs = sorted((int(m.group(1) or 0), p) for p in d.glob("mavlink*.tlog")
                  if (m := TLOG_SEGMENT.match(p.name)))
    out = []
    for _, p in segs:
        ts, tail = _tlog_times(p.read_bytes())
        out.append({"name": p.name, "records": len(ts), "t_first": min(ts) if ts else None,
                    "t_last": max(ts) if ts else None, "trailing_bytes": tail})
    return out


def _utc(t: float | None) -> str:
    return "?" if t is None else datetime.fromtimestamp(t, timezone.utc).strftime("%H:%M:%S.%f")[:-3]


def _recording_lines(run_dir) -> list[str]:
    """The joined recording: one row per segment, the gaps between them (a restart) and the total."""
    segs = tlog_segments(run_dir)
    if not segs:
        return []
    lines = ["", "## Recordings", "", "| MAVLink segment | records | first (UTC) | last (UTC) | gap before |",
             "|---|---|---|---|---|"]
    prev = None
    for g in segs:
        gap = "" if prev is None or g["t_first"] is None else f"{g['t_first'] - prev:.1f} s"
        bad = f" ({g['trailing_bytes']} trailing bytes)" if g["trailing_bytes"] else ""
        lines.append(f"| {g['name']} | {g['records']}{bad} | {_utc(g['t_first'])} | {_utc(g['t_last'])} | {gap} |")
        prev = g["t_last"] if g["t_last"] is not None else prev
    firsts = [g["t_first"] for g in segs if g["t_first"] is not None]
    lasts = [g["t_last"] for g in segs if g["t_last"] is not None]
    span = f", {max(lasts) - min(firsts):.1f} s" if firsts else ""
    lines.append(f"| joined ({len(segs)} segments) | {sum(g['records'] for g in segs)} | {_utc(min(firsts, default=None))}"
                 f" | {_utc(max(lasts, default=None))} | {span.lstrip(', ')} span |")
    if len(segs) > 1:
        lines += ["", f"The ground station was started {len(segs)} times on this folder; "
                  "`groundstation.recorder.read_tlog_segments` and `replay` read the segments as one recording."]
    return lines


def write_report(run_dir, field=None, prior=None) -> Path:
    """Figures + ``report.md`` for one run folder; returns the report path."""
    run = read_run(run_dir)
    s = run.summary
    figs = Path(run.path) / "figures"
    title = f"{s.method} · seed {'?' if s.seed is None else s.seed} · {len(run.maps)} agents"
    out = [fig_panels(figs / "panels.png", field, None if prior is None else prior.points_m,
                      None if prior is None else prior.weights, run.maps, run.trajectories, title)]
    out.append(fig_w2(figs / "w2.png", w2_curves(s), s.w2_prior, s.w2_floor))
    loss = fig_mlp_loss(figs / "mlp_loss.png", s.extras.get("mlp_loss") or {})
    if loss:
        out.append(loss)
    lines = [f"# Mission report: {title}", ""] + _merit_lines(s) + _outcome_lines(s) + _event_lines(s.events)
    lines += _recording_lines(run.path)
    lines += [""] + [f"![{p.stem}](figures/{p.name})" for p in out] + [""]
    rp = Path(run.path) / "report.md"
    rp.write_text("\n".join(lines))
    return rp


def w2_curves(s: RunSummary) -> dict[str, tuple[list, list]]:
    """The curves of Fig. 3: team map, coverage and each agent (``extras.w2_agents_series``)."""
    series = {}
    ts = s.series
    if ts.w2_map:
        series["team map"] = (ts.t_s, ts.w2_map)
    if ts.w2_coverage:
        series["coverage"] = (ts.t_s, ts.w2_coverage)
    for name, pts in (s.extras.get("w2_agents_series") or {}).items():
        if pts:
            arr = np.asarray(pts, float).reshape(-1, 2)
            series[name] = (arr[:, 0].tolist(), arr[:, 1].tolist())
    return series


def _merit_lines(s: RunSummary) -> list[str]:
    lines = ["| figure of merit | value |", "|---|---|",
             f"| team-map W2 (final, 2 m grid) | {_fmt(s.w2_map_final)} |",
             f"| coverage W2 (final) | {_fmt(s.w2_coverage_final)} |",
             f"| prior W2 | {_fmt(s.w2_prior)} |",
             f"| finite-sample floor (Lloyd, N_s points) | {_fmt(s.w2_floor)} |"]
    if s.w2_map_final and s.w2_floor:
        lines.append(f"| W2 / floor | {s.w2_map_final / s.w2_floor:.2f} |")
    gk = s.extras.get("groundstation_kernel_map")
    if isinstance(gk, dict):      # a kernel mission: the ground station's own fusion of the blocks it heard
        lines.append(f"| ground station's fused kernel map W2 (final; origins {gk.get('origins')}) | "
                     f"{_fmt(gk.get('w2_final'))} |")
    for k, v in s.timings.items():
        lines.append(f"| {k} | {v:.3g} |" if isinstance(v, (int, float)) else f"| {k} | {v} |")
    if s.w2_agents_final:
        lines += ["", "| agent | final map W2 |", "|---|---|"]
        lines += [f"| {k} | {_fmt(v)} |" for k, v in s.w2_agents_final.items()]
    ag = s.extras.get("agents") or {}
    if ag and all(isinstance(v, dict) for v in ag.values()):
        lines += ["", "| agent process | exit code | steps done | sample sets merged |", "|---|---|---|---|"]
        for k, v in ag.items():
            lines.append(f"| {k} | {v.get('exit_code', '?')} | {v.get('steps_done', '?')} | {v.get('merges', '?')} |")
    if s.faults:
        lines += ["", "## Fault injection", ""]
        lines += [f"- {k}: {v}" for k, v in s.faults.items()]
    return lines


def _outcome_lines(s: RunSummary) -> list[str]:
    """The launcher's account of the faults (``extras.outcome``): who was killed when, which vehicle
    the lockstep clock detached, the failsafe its autopilot took in sim time, who finished."""
    outcome = s.extras.get("outcome")
    if not outcome:
        return []
    clock = s.timings.get("clock")
    return ["", "## Outcome" + (f" (clock: {clock})" if clock else ""), ""] + [f"- {line}" for line in outcome]


def _event_lines(events: list, limit: int = 60) -> list[str]:
    if not events:
        return []
    lines = ["", "## What happened", ""]
    groups = _group_events(events)
    for g in groups[:limit]:
        t = g["t"]
        ts = f"t = {t:.1f} s" if isinstance(t, (int, float)) else "t = ?"
        if g["n"] > 1:
            ts += f" (first of {g['n']}, last t = {g['t_last']:.1f} s)" if isinstance(g["t_last"], (int, float)) \
                else f" (x{g['n']})"
        lvl = f" ({g['level']})" if g["level"] not in (None, "info") else ""
        lines.append(f"- {ts} · {g['sources']}: {g['text']}{lvl}")
    if len(groups) > limit:
        lines.append(f"- ... {len(groups) - limit} more in summary.json (events)")
    return lines
