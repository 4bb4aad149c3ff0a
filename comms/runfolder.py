"""The run folder of DESIGN.md §7, shared by every program that writes or reads one.

``summary.json`` (parameters, seed, method, final and time-series W2 of the team map and
coverage, timings, free-form extras), ``maps.npz`` (``agent<sysid>_points`` (N, 2),
``agent<sysid>_weights`` (N,)), ``trajectories.npz`` (``agent<sysid>`` (K, 2) positions) and a
``figures/`` folder. Pure file I/O with validation: a malformed folder raises RunFolderError
naming the file and the problem.
"""
from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["RunFolderError", "RunData", "write_run", "read_run", "json_safe"]

_AGENT_RE = re.compile(r"^agent(\d+)(?:_(points|weights))?$")


class RunFolderError(ValueError):
    """A run folder is missing a file or holds malformed content."""


@dataclass(frozen=True)
class RunData:
    path: Path
    summary: dict
    maps: dict[int, tuple[np.ndarray, np.ndarray]]
    trajectories: dict[int, np.ndarray]


def json_safe(obj):
    """Convert numpy scalars/arrays and non-finite floats (→ None) for strict JSON."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_run(run_dir: str | os.PathLike, summary: dict,
              maps: dict[int, tuple[np.ndarray, np.ndarray]],
              trajectories: dict[int, np.ndarray]) -> Path:
    """Write (or overwrite) the three files of a run folder atomically per file."""
    d = Path(run_dir)
    (d / "figures").mkdir(parents=True, exist_ok=True)
    arrays = {}
    for sysid, (pts, w) in maps.items():
        arrays[f"agent{int(sysid)}_points"] = np.asarray(pts, float).reshape(-1, 2)
        arrays[f"agent{int(sysid)}_weights"] = np.asarray(w, float).ravel()
    _atomic_npz(d / "maps.npz", arrays)
    _atomic_npz(d / "trajectories.npz",
                {f"agent{int(s)}": np.asarray(t, float).reshape(-1, 2) for s, t in trajectories.items()})
    tmp = d / "summary.json.tmp"
    tmp.write_text(json.dumps(json_safe(summary), indent=2, allow_nan=False))
    os.replace(tmp, d / "summary.json")
    return d


def _atomic_npz(path: Path, arrays: dict) -> None:
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def read_run(run_dir: str | os.PathLike) -> RunData:
    d = Path(run_dir)
    if not d.is_dir():
        raise RunFolderError(f"{d}: not a run folder (no such directory)")
    sp = d / "summary.json"
    try:
        summary = json.loads(sp.read_text())
    except FileNotFoundError:
        raise RunFolderError(f"{sp}: missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{sp}: not valid JSON ({exc})") from exc
    if not isinstance(summary, dict):
        raise RunFolderError(f"{sp}: top level must be an object")
    maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    raw = _load_npz(d / "maps.npz")
    for key in raw:
        m = _AGENT_RE.match(key)
        if not m or m.group(2) is None:
            raise RunFolderError(f"{d / 'maps.npz'}: unexpected key {key!r}")
        sysid = int(m.group(1))
        if sysid in maps:
            continue
        try:
            pts, w = raw[f"agent{sysid}_points"], raw[f"agent{sysid}_weights"]
        except KeyError as exc:
            raise RunFolderError(f"{d / 'maps.npz'}: agent{sysid} lacks {exc.args[0]}") from None
        if pts.ndim != 2 or pts.shape[1] != 2 or w.shape != (len(pts),):
            raise RunFolderError(f"{d / 'maps.npz'}: agent{sysid} has points {pts.shape}, weights {w.shape}")
        maps[sysid] = (pts, w)
    traj: dict[int, np.ndarray] = {}
    for key, arr in _load_npz(d / "trajectories.npz").items():
        m = _AGENT_RE.match(key)
        if not m or m.group(2) is not None or arr.ndim != 2 or arr.shape[1] != 2:
            raise RunFolderError(f"{d / 'trajectories.npz'}: bad entry {key!r} {arr.shape}")
        traj[int(m.group(1))] = arr
    return RunData(d, summary, dict(sorted(maps.items())), dict(sorted(traj.items())))


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: np.array(z[k]) for k in z.files}
    except FileNotFoundError:
        raise RunFolderError(f"{path}: missing") from None
    except Exception as exc:
        raise RunFolderError(f"{path}: unreadable ({exc.__class__.__name__}: {exc})") from exc
