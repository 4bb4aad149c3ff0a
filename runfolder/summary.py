"""The typed, versioned ``summary.json`` of a run folder (DESIGN §7): one schema for every writer.

Three programs write a run folder and all of them fill this one record:

- ``harness="in-process"``: ``python -m experiments`` (one process, N agents plus the world);
- ``harness="networked"``: the ground station's team folder after a networked mission;
- ``harness="onboard"``: one agent's own folder (the agent never sees the truth, so its W2 fields
  stay ``None``; the agent-only fields below are filled instead).

Values are JSON-shaped (numbers, strings, ``None``, lists, dicts): the constructor normalizes
numpy scalars and arrays, tuples and paths, and turns non-finite floats into ``None``, so
``RunSummary.from_json(s.to_json()) == s``. Unknown keyword arguments are a ``TypeError``; a value
of the wrong type is a ``SummaryError``.

Reading: ``from_dict`` / ``from_json`` accept the current ``schema_version`` (every key present,
no unknown key) and files written before the schema was versioned (no ``schema_version`` key:
version 0, missing keys take their defaults, the agent's old ``"program": "onboard"`` becomes
``harness="onboard"``). A newer version fails with one line naming both versions.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SummaryError

__all__ = ["SCHEMA_VERSION", "HARNESSES", "Series", "RunSummary", "json_safe"]

SCHEMA_VERSION = 1
"""Version written by this code. 0 = the unversioned summaries written before it (still read)."""
HARNESSES = ("in-process", "networked", "onboard")


def json_safe(obj):
    """Convert numpy scalars/arrays, tuples, paths and non-finite floats (→ None) for strict JSON."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


_KINDS = {
    "str": ("a string", lambda v: isinstance(v, str)),
    "str?": ("a string or null", lambda v: v is None or isinstance(v, str)),
    "int?": ("an integer or null", lambda v: v is None or (isinstance(v, int) and not isinstance(v, bool))),
    "num?": ("a number or null", lambda v: v is None or _number(v)),
    "dict": ("an object", lambda v: isinstance(v, dict)),
    "dict?": ("an object or null", lambda v: v is None or isinstance(v, dict)),
    "list": ("a list", lambda v: isinstance(v, list)),
    "num?-dict": ("an object of numbers or nulls",
                  lambda v: isinstance(v, dict) and all(x is None or _number(x) for x in v.values())),
    "num?-list": ("a list of numbers or nulls",
                  lambda v: isinstance(v, list) and all(x is None or _number(x) for x in v)),
}
"""JSON kinds of the summary's fields: name -> (description, check)."""


def _check(name: str, value, kind: str) -> None:
    """Raise SummaryError unless ``value`` is of ``kind`` (a key of _KINDS)."""
    text, ok = _KINDS[kind]
    if not ok(value):
        raise SummaryError(f"summary key {name!r}: expected {text}, got {type(value).__name__} {_short(value)}")


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _freeze_json(obj, name: str) -> None:
    """Normalize the JSON-shaped fields of a frozen dataclass in place, then type-check them."""
    for f in dataclasses.fields(obj):
        v = json_safe(getattr(obj, f.name))
        object.__setattr__(obj, f.name, v)
    for f in dataclasses.fields(obj):
        kind = f.metadata.get("kind")
        if kind:
            _check(f"{name}{f.name}", getattr(obj, f.name), kind)


def _field(default, kind: str):
    """A dataclass field with its JSON kind (checked in __post_init__); [] and {} become factories."""
    if isinstance(default, (dict, list)):
        return dataclasses.field(default_factory=type(default), metadata={"kind": kind})
    return dataclasses.field(default=default, metadata={"kind": kind})


@dataclass(frozen=True)
class Series:
    """W2 against the truth every evaluation (``t_s`` in mission time); each list is empty or as
    long as ``t_s``."""

    t_s: list = _field([], "num?-list")
    """Mission time of each evaluation (s)."""
    w2_map: list = _field([], "num?-list")
    """W2 of the team map (m), None where it could not be evaluated."""
    w2_coverage: list = _field([], "num?-list")
    """W2 of the team's coverage so far (m)."""
    coverage_progress: list = _field([], "num?-list")
    """Mission progress 0..1 at each evaluation (networked runs; empty in-process)."""

    def __post_init__(self) -> None:
        _freeze_json(self, "series.")
        n = len(self.t_s)
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v and len(v) != n:
                raise SummaryError(f"summary key 'series.{f.name}': {len(v)} values for {n} times (t_s)")

    def to_dict(self) -> dict:
        return {f.name: list(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d, strict: bool = True) -> "Series":
        if not isinstance(d, dict):
            raise SummaryError(f"summary key 'series': expected an object, got {type(d).__name__}")
        _keys(d, cls, strict, "series.")
        return cls(**d)


@dataclass(frozen=True)
class RunSummary:
    """``summary.json``: what ran, with which parameters, and how well it mapped the truth."""

    harness: str = dataclasses.field(metadata={"kind": "str"})
    """Who wrote the folder: one of HARNESSES (required)."""
    method: str = _field("d2oc", "str")
    """Method name (experiments registry: d2oc, d2oc-ai, static, baselines ...)."""
    seed: int | None = _field(None, "int?")
    """Seed of the run (sim, sensor noise, agents)."""
    scenario: str | None = _field(None, "str?")
    """Scenario name (the field's stem)."""
    field: str | None = _field(None, "str?")
    """Ground-truth field .npz the run flew over (simulation), as given."""
    prior: str | None = _field(None, "str?")
    """Prior .npz, as given."""
    n_agents: int | None = _field(None, "int?")
    """Team size (networked runs; in-process it is in parameters.mission)."""
    parameters: dict = _field({}, "dict")
    """Configuration sections (mission, d2oc, sensor, quad, agent ...), as dicts."""
    w2_map_final: float | None = _field(None, "num?")
    """Final W2 of the team map against the truth on the final grid (m); None without a truth."""
    w2_coverage_final: float | None = _field(None, "num?")
    """Final W2 of the team's time-averaged coverage (m)."""
    w2_agents_final: dict = _field({}, "num?-dict")
    """``{"agent<sysid>": W2 (m)}`` of each agent's own final map."""
    w2_prior: float | None = _field(None, "num?")
    """W2 of the prior (m): the level a static map holds."""
    w2_floor: float | None = _field(None, "num?")
    """Finite-sample floor (Lloyd, N_s points) on the final grid (m)."""
    series: Series = dataclasses.field(default_factory=Series)
    """W2 time series."""
    timings: dict = _field({}, "dict")
    """Wall and sim times, speedups, per-step statistics (harness-specific keys)."""
    extras: dict = _field({}, "dict")
    """Method- and harness-specific records (mlp_loss, w2_agents_series, counters, agents ...)."""
    events: list = _field([], "list")
    """What happened: ``{sim_time_s, level, source, text}``, in time order (networked)."""
    faults: dict = _field({}, "dict")
    """Injected faults, ``{"<kind> <sysid>": description}`` (networked)."""
    mission_start_sim_s: float | None = _field(None, "num?")
    """Vehicle time at which the mission clock started (networked)."""
    time_base: str | None = _field(None, "str?")
    """How the times of the series and events are counted, when not plain mission time."""
    sysid: int | None = _field(None, "int?")
    """The agent's MAVLink system id (onboard)."""
    flight_stack: str | None = _field(None, "str?")
    """PX4 or ArduPilot, as detected by the agent (onboard)."""
    exit: dict | None = _field(None, "dict?")
    """``{code, reason, phase}`` of the agent's exit (onboard)."""
    steps_done: int | None = _field(None, "int?")
    """D²OC steps the agent completed (onboard)."""
    steps_total: int | None = _field(None, "int?")
    """D²OC steps the agent was asked for (onboard)."""
    transitions: list = _field([], "list")
    """The flight sequence's phase transitions (onboard)."""
    operator_commands: list = _field([], "list")
    """Operator commands the agent received (onboard)."""
    merges: list = _field([], "list")
    """Peer sample sets merged: time, peer, positions, distance (onboard)."""
    trajectory_times_s: list = _field([], "list")
    """Vehicle time of each trajectory point (onboard)."""
    counters: dict = _field({}, "dict")
    """Mission, setpoint, link and drop counters (onboard)."""
    sensor: dict = _field({}, "dict")
    """Gas-sensor adapter: kind, readings, bad lines by kind, refused streams (onboard)."""
    mlp_loss: list = _field([], "list")
    """``[step, loss]`` of each online MLP update (onboard; in-process ones are in extras)."""
    note: str | None = _field(None, "str?")
    """Free text for a human reader."""
    schema_version: int = dataclasses.field(default=SCHEMA_VERSION)
    """Version of this schema the record follows (SCHEMA_VERSION when written)."""

    def __post_init__(self) -> None:
        if isinstance(self.series, dict):
            object.__setattr__(self, "series", Series.from_dict(self.series, strict=False))
        if not isinstance(self.series, Series):
            raise SummaryError(f"summary key 'series': expected an object, got {type(self.series).__name__}")
        _freeze_json(self, "")      # json_safe leaves the Series object as it is
        if self.schema_version != SCHEMA_VERSION:
            raise SummaryError(f"summary schema_version {self.schema_version!r}: this code writes "
                               f"version {SCHEMA_VERSION} only")
        if self.harness not in HARNESSES:
            raise SummaryError(f"summary key 'harness': {self.harness!r} is not one of {', '.join(HARNESSES)}")

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        d = {"schema_version": self.schema_version}
        for f in dataclasses.fields(self):
            if f.name != "schema_version":
                d[f.name] = self.series.to_dict() if f.name == "series" else getattr(self, f.name)
        return json_safe(d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False)

    @classmethod
    def from_dict(cls, d) -> "RunSummary":
        """Parse a decoded ``summary.json`` of the current or a legacy (unversioned) version."""
        if not isinstance(d, dict):
            raise SummaryError(f"summary: top level must be an object, got {type(d).__name__}")
        d = dict(d)
        version = d.pop("schema_version", 0)
        if isinstance(version, bool) or not isinstance(version, int):
            raise SummaryError(f"summary key 'schema_version': expected an integer, got {_short(version)}")
        if version > SCHEMA_VERSION or version < 0:
            raise SummaryError(f"summary schema_version {version} is not readable here "
                               f"(this code reads versions 0..{SCHEMA_VERSION}); update d2oc-swarm")
        if version == 0:
            d = _upgrade_v0(d)
        _keys(d, cls, strict=version >= 1, prefix="", skip=("schema_version",))
        series = d.pop("series", {})
        return cls(**d, series=Series.from_dict(series, strict=version >= 1))

    @classmethod
    def from_json(cls, text: str) -> "RunSummary":
        try:
            d = json.loads(text)
        except (json.JSONDecodeError, TypeError) as exc:
            raise SummaryError(f"summary: not valid JSON ({exc})") from exc
        return cls.from_dict(d)


def _keys(d: dict, cls, strict: bool, prefix: str, skip: tuple = ()) -> None:
    """Unknown keys are always an error; missing keys are one unless ``strict`` is False."""
    names = {f.name for f in dataclasses.fields(cls)} - set(skip)
    unknown = sorted(set(d) - names)
    if unknown:
        raise SummaryError(f"summary: unknown key{'s' if len(unknown) > 1 else ''} "
                           f"{', '.join(prefix + k for k in unknown)}")
    missing = sorted(names - set(d))
    if strict and missing:
        raise SummaryError(f"summary: missing key{'s' if len(missing) > 1 else ''} "
                           f"{', '.join(prefix + k for k in missing)}")


def _upgrade_v0(d: dict) -> dict:
    """The unversioned summaries written before SCHEMA_VERSION 1: same keys, except the agent's
    ``"program": "onboard"`` (now ``harness``)."""
    program = d.pop("program", None)
    if program is not None:
        if program != "onboard":
            raise SummaryError(f"summary (version 0) key 'program': {program!r} is not 'onboard'")
        d.setdefault("harness", "onboard")
    return d
