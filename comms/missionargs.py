"""``--mission FILE`` for every program: the mission file's keys become the defaults of the
program's own flags, and a flag given on the command line overrides its key.

Each program keeps its flags and its frozen config; this module only decides, per program, which
key feeds which flag (a :class:`ProgramSpec` of :class:`Binding` rows), and writes that table
into the program's ``--help``. A program calls :func:`add_mission_arg` when it builds its parser
and :func:`parse_with_mission` instead of ``parse_args``; the namespace it gets back holds the
file's values where no flag was given and ``args.mission`` is the loaded
:class:`comms.missionfile.Mission` (or None), for the checks that need the program's own data
(:func:`area_outside`: the survey area against a simulator's field).

A broken or contradictory file ends the program with one line on stderr and exit code 2, as a
bad flag does.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from .missionfile import Mission, MissionFileError, load_mission, uniform_prior_file

__all__ = ["Binding", "ProgramSpec", "ONBOARD", "SIM_VEHICLE", "GROUNDSTATION_MISSION", "EXPERIMENTS",
           "add_mission_arg", "parse_with_mission", "explicit_dests", "area_outside", "mission_help"]


@dataclass(frozen=True)
class Binding:
    """One mission-file key feeding one flag."""

    key: str
    """The key as a crew reads it, e.g. ``[team] sysids``."""
    flag: str
    """The flag it sets (and that overrides it), e.g. ``--agents``."""
    dest: str
    """The flag's argparse dest."""
    value: Callable[[Mission], Any]
    """The flag's value from the mission, of the type the flag's own parser would produce."""
    how: str = ""
    """How the value is derived, for --help (empty: the key's value as is)."""
    also: tuple[str, ...] = ()
    """Dests of further flags that also override this key (onboard's --scenario names a prior)."""


@dataclass(frozen=True)
class ProgramSpec:
    """What one program takes from the mission file."""

    prog: str
    """The program's error prefix, e.g. ``onboard``."""
    bindings: tuple[Binding, ...]
    others: str
    """What becomes of the other keys (not read, checked, passed on), for --help."""
    check: Callable[[argparse.Namespace, Mission, frozenset[str]], str | None] | None = None
    """A contradiction check on the merged flags (None: none); returns the error text."""


def _prior(m: Mission) -> Path:
    return uniform_prior_file(m)


def _domain(m: Mission) -> list[float]:
    return [float(v) for v in m.domain_m]


_AREA_HOW = "the polygon's bounding box (xmin xmax ymin ymax) in the mission ENU frame, m"
_PRIOR_HOW = ('its .npz, or for "uniform" N_s equal-weight points over the polygon written once to '
              '<tmp>/d2oc-mission-priors')
_TEAM_HOW = "the number of sysids"


def _onboard_check(args: argparse.Namespace, m: Mission, given: frozenset[str]) -> str | None:
    if "agents" not in given and args.sysid not in m.team.sysids:
        return f"--sysid {args.sysid} is not in the mission's team [team] sysids {list(m.team.sysids)}"
    return None


ONBOARD = ProgramSpec(
    prog="onboard",
    bindings=(
        Binding("[team] sysids", "--agents", "agents", lambda m: m.team.n_agents,
                _TEAM_HOW + "; --sysid must be one of them"),
        Binding("[area]", "--domain", "domain", _domain, _AREA_HOW),
        Binding("[area] fence_margin_m", "--fence-margin-m", "fence_margin_m", lambda m: m.area.fence_margin_m),
        Binding("[mission] n_samples", "--n-samples", "n_samples", lambda m: m.n_samples),
        Binding("[mission] steps", "--steps", "steps", lambda m: m.steps),
        Binding("[mission] dt_s", "--dt", "dt", lambda m: m.dt_s),
        Binding("[mission] end_action", "--end-action", "end_action", lambda m: m.end_action),
        Binding("[mission] prior", "--prior", "prior", _prior, _PRIOR_HOW + "; --scenario overrides it too",
                also=("scenario",)),
        Binding("[altitude] above_home_m", "--takeoff-alt", "takeoff_alt", lambda m: m.altitude.above_home_m),
    ),
    others="[origin] and [area] also give the mission frame (onboard.framing: --mission-origin "
           "overrides the origin) and the autopilot geofence; not read here: "
           "[altitude] min_above_ground_m, [mission] name",
    check=_onboard_check,
)

SIM_VEHICLE = ProgramSpec(
    prog="sim_vehicle",
    bindings=(
        Binding("[team] sysids", "--n", "n", lambda m: m.team.n_agents, _TEAM_HOW + " (vehicle i has sysid i)"),
        Binding("[origin] lat", "--home-lat-deg", "home_lat_deg", lambda m: m.origin.lat_deg),
        Binding("[origin] lon", "--home-lon-deg", "home_lon_deg", lambda m: m.origin.lon_deg),
        Binding("[origin] alt_amsl_m", "--home-alt-m", "home_alt_m", lambda m: m.origin.alt_m),
    ),
    others="not read here: [mission], [altitude]; [area] is checked: it must lie inside the --field extent "
           "(the field is in the mission frame)",
)

GROUNDSTATION_MISSION = ProgramSpec(
    prog="groundstation mission",
    bindings=(
        Binding("[team] sysids", "--n", "n", lambda m: m.team.n_agents, _TEAM_HOW),
        Binding("[mission] steps", "--steps", "steps", lambda m: m.steps),
        Binding("[mission] dt_s", "--dt", "dt", lambda m: m.dt_s),
        Binding("[mission] prior", "--prior", "prior", lambda m: str(_prior(m)), _PRIOR_HOW),
        Binding("[altitude] above_home_m", "--takeoff-alt", "takeoff_alt", lambda m: m.altitude.above_home_m),
    ),
    others="the file goes on as --mission to sim_vehicle and every agent, which take [origin], "
           "[area], N_s and end_action from it (the flags above go to them explicitly and win there "
           "too); [area] must lie inside the --field extent",
)

EXPERIMENTS = ProgramSpec(
    prog="experiments",
    bindings=(
        Binding("[team] sysids", "--agents", "agents", lambda m: m.team.n_agents, _TEAM_HOW),
        Binding("[area]", "--domain", "domain", _domain, _AREA_HOW),
        Binding("[mission] n_samples", "--n-samples", "n_samples", lambda m: m.n_samples),
        Binding("[mission] steps", "--steps", "steps", lambda m: m.steps),
        Binding("[mission] dt_s", "--dt", "dt", lambda m: m.dt_s),
        Binding("[mission] prior", "--prior", "prior", lambda m: str(_prior(m)), _PRIOR_HOW),
    ),
    others="not read here: [origin], [altitude], [mission] end_action, [area] fence_margin_m (an in-process 2-D "
           "mission); [area] must lie inside the --field extent",
)


def mission_help(spec: ProgramSpec) -> str:
    """The --mission help: which key sets which flag."""
    rows = "; ".join(f"{b.key} -> {b.flag}" + (f" ({b.how})" if b.how else "") for b in spec.bindings)
    return ("mission TOML file (check it first: python -m comms.missionfile FILE). Its keys set these "
            f"flags, and each flag given on the command line overrides its key: {rows}. "
            f"Other keys: {spec.others}.").replace("%", "%%")


def add_mission_arg(parser: argparse.ArgumentParser, spec: ProgramSpec) -> None:
    """Add ``--mission FILE`` with the spec's table as its help."""
    parser.add_argument("--mission", type=Path, default=None, metavar="FILE", help=mission_help(spec))


def explicit_dests(parser: argparse.ArgumentParser, argv: list[str]) -> frozenset[str]:
    """The dests of the flags ``argv`` really gives (abbreviations and ``--x=v`` included):
    ``argv`` parsed again with every default suppressed."""
    saved = [(a, a.default) for a in parser._actions]
    try:
        for a, _ in saved:
            a.default = argparse.SUPPRESS
        ns, _ = parser.parse_known_args(argv, argparse.Namespace())
    finally:
        for a, d in saved:
            a.default = d
    return frozenset(vars(ns))


def _die(prog: str, message: str) -> None:
    sys.stderr.write(f"{prog}: error: {' '.join(message.split())}\n")
    raise SystemExit(2)


def parse_with_mission(parser: argparse.ArgumentParser, argv: list[str] | None,
                       spec: ProgramSpec) -> argparse.Namespace:
    """``parser.parse_args(argv)``, then the mission file's values for every bound flag not
    given on the command line; ``args.mission`` becomes the Mission (or stays None). A bad file
    or a contradiction: one line on stderr, SystemExit(2)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    path = getattr(args, "mission", None)
    if path is None:
        return args
    try:
        mission = load_mission(path)
    except MissionFileError as exc:
        _die(spec.prog, f"--mission {exc}" if exc.source else f"--mission {path}: {exc}")
    given = explicit_dests(parser, argv)
    for b in spec.bindings:
        if b.dest not in given and not any(d in given for d in b.also):
            try:
                setattr(args, b.dest, b.value(mission))
            except (MissionFileError, OSError) as exc:
                _die(spec.prog, f"--mission {path}: {b.key}: {exc}")
    if spec.check is not None:
        problem = spec.check(args, mission, given)
        if problem:
            _die(spec.prog, f"--mission {path}: {problem}")
    args.mission = mission
    return args


def area_outside(mission: Mission | None, extent_m, what: str, tol_m: float = 1.0) -> str | None:
    """Why the mission's area does not fit inside a field's extent (xmin, xmax, ymin, ymax) in
    the mission frame, or None (also for no mission)."""
    if not isinstance(mission, Mission):
        return None
    x0, x1, y0, y1 = mission.domain_m
    e0, e1, f0, f1 = (float(v) for v in extent_m)
    if x0 < e0 - tol_m or x1 > e1 + tol_m or y0 < f0 - tol_m or y1 > f1 + tol_m:
        return (f"--mission {mission.path.name}: the area's domain "
                f"[{x0:.1f}, {x1:.1f}, {y0:.1f}, {y1:.1f}] m lies outside {what}'s extent "
                f"[{e0:g}, {e1:g}, {f0:g}, {f1:g}] m (a field for this site, in the mission frame, is needed)")
    return None
