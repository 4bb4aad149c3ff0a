"""The run folder of DESIGN.md §7: the one writer and reader every program uses.

``summary.json`` (a ``RunSummary``), ``maps.npz`` (``agent<sysid>_points`` (N, 2),
``agent<sysid>_weights`` (N,)), ``trajectories.npz`` (``agent<sysid>`` (K, 2) positions) and a
``figures/`` folder. Pure file I/O with validation: a malformed folder raises RunFolderError
(a SummaryError for the summary) naming the file and the problem. Each file is written
atomically (temporary file, then rename).
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import RunFolderError, SummaryError
from .summary import RunSummary

__all__ = ["SUMMARY_NAME", "RunData", "write_run", "read_run", "write_summary", "read_summary"]

SUMMARY_NAME = "summary.json"
_AGENT_RE = re.compile(r"^agent(\d+)(?:_(points|weights))?$")


@dataclass(frozen=True)
class RunData:
    """One run folder as read back."""

    path: Path
    """The folder."""
    summary: RunSummary
    """Its summary.json."""
    maps: dict[int, tuple[np.ndarray, np.ndarray]]
    """sysid -> (points (N, 2) m, weights (N,)), sorted by sysid."""
    trajectories: dict[int, np.ndarray]
    """sysid -> (K, 2) positions (m), sorted by sysid."""


def write_summary(run_dir: str | os.PathLike, summary: RunSummary) -> Path:
    """Write (or overwrite) ``run_dir/summary.json`` atomically; returns its path."""
    if not isinstance(summary, RunSummary):
        raise TypeError(f"write_summary needs a RunSummary, got {type(summary).__name__}")
    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / (SUMMARY_NAME + ".tmp")
    tmp.write_text(summary.to_json())
    os.replace(tmp, d / SUMMARY_NAME)
    return d / SUMMARY_NAME


def read_summary(run_dir: str | os.PathLike) -> RunSummary:
    """The summary of a run folder; RunFolderError if it is missing, SummaryError if malformed."""
    d = Path(run_dir)
    if not d.is_dir():
        raise RunFolderError(f"{d}: not a run folder (no such directory)")
    sp = d / SUMMARY_NAME
    try:
        text = sp.read_text()
    except FileNotFoundError:
        raise RunFolderError(f"{sp}: missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{sp}: unreadable ({exc})") from exc
    try:
        return RunSummary.from_json(text)
    except SummaryError as exc:
        raise SummaryError(f"{sp}: {exc}") from exc


def write_run(run_dir: str | os.PathLike, summary: RunSummary,
              maps: dict[int, tuple[np.ndarray, np.ndarray]],
              trajectories: dict[int, np.ndarray]) -> Path:
    """Write (or overwrite) the three files of a run folder, each atomically; returns the folder."""
    if not isinstance(summary, RunSummary):
        raise TypeError(f"write_run needs a RunSummary, got {type(summary).__name__}")
    d = Path(run_dir)
    (d / "figures").mkdir(parents=True, exist_ok=True)
    arrays = {}
    for sysid, (pts, w) in maps.items():
        arrays[f"agent{int(sysid)}_points"] = np.asarray(pts, float).reshape(-1, 2)
        arrays[f"agent{int(sysid)}_weights"] = np.asarray(w, float).ravel()
    _atomic_npz(d / "maps.npz", arrays)
    _atomic_npz(d / "trajectories.npz",
                {f"agent{int(s)}": np.asarray(t, float).reshape(-1, 2) for s, t in trajectories.items()})
    write_summary(d, summary)
    return d


def _atomic_npz(path: Path, arrays: dict) -> None:
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def read_run(run_dir: str | os.PathLike) -> RunData:
    """Read and validate a whole run folder."""
    d = Path(run_dir)
    summary = read_summary(d)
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
