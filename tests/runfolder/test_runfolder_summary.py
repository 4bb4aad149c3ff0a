"""The typed summary: JSON round trip, normalization, strict keys, versions, legacy files."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from runfolder import SCHEMA_VERSION, RunSummary, Series, SummaryError


def _full() -> RunSummary:
    return RunSummary(
        harness="networked", method="d2oc-ai", seed=np.int64(4), scenario="landfill",
        field="a/landfill.npz", prior="a/landfill_prior.npz", n_agents=3,
        parameters={"mission": {"n": 3, "dt_s": 0.2, "wind": (1.0, 0.5)}},
        w2_map_final=np.float64(12.5), w2_coverage_final=30.25, w2_agents_final={"agent1": 13.0, "agent2": None},
        w2_prior=35.0, w2_floor=2.4,
        series={"t_s": [0.0, 30.0], "w2_map": [35.0, float("nan")], "w2_coverage": [60.0, 45.0],
                "coverage_progress": [0.0, 0.5]},
        timings={"wall_s": 10.0, "speedup_held": None}, extras={"provenance": {1: np.int32(3)}},
        events=[{"sim_time_s": 1.5, "level": "warning", "source": "launcher", "text": "x"}],
        faults={"kill_agent 2": "at mission time 300 s"}, mission_start_sim_s=12.0,
        time_base="mission time")


def test_round_trip_is_exact_and_values_are_json_shaped():
    s = _full()
    assert s.schema_version == SCHEMA_VERSION
    assert type(s.seed) is int and type(s.w2_map_final) is float
    assert s.series.w2_map == [35.0, None]                   # non-finite -> None
    assert s.parameters["mission"]["wind"] == [1.0, 0.5]     # tuple -> list
    assert s.extras["provenance"] == {"1": 3}                # JSON object keys are strings
    text = s.to_json()
    d = json.loads(text)
    assert d["schema_version"] == SCHEMA_VERSION and list(d)[0] == "schema_version"
    assert set(d) == {f for f in RunSummary.__dataclass_fields__}
    back = RunSummary.from_json(text)
    assert back == s and back.to_json() == text
    assert isinstance(back.series, Series) and back.series.t_s == [0.0, 30.0]


def test_unknown_key_is_an_error_when_building_and_when_reading():
    with pytest.raises(TypeError, match="w2_mapp_final"):
        RunSummary(harness="in-process", w2_mapp_final=1.0)
    d = _full().to_dict()
    d["colour"] = "blue"
    with pytest.raises(SummaryError, match="unknown key colour"):
        RunSummary.from_dict(d)
    d = _full().to_dict()
    d["series"]["w2_agent"] = []
    with pytest.raises(SummaryError, match="unknown key series.w2_agent"):
        RunSummary.from_dict(d)


def test_missing_keys_of_the_current_version_are_named():
    d = _full().to_dict()
    del d["w2_floor"], d["events"]
    with pytest.raises(SummaryError, match="missing keys events, w2_floor"):
        RunSummary.from_dict(d)
    d = _full().to_dict()
    del d["series"]["coverage_progress"]
    with pytest.raises(SummaryError, match="missing key series.coverage_progress"):
        RunSummary.from_dict(d)
    with pytest.raises(TypeError, match="harness"):
        RunSummary()                                        # the writer must say who it is


def test_a_newer_or_bad_version_fails_with_one_line_naming_it():
    d = _full().to_dict()
    d["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(SummaryError) as e:
        RunSummary.from_dict(d)
    msg = str(e.value)
    assert f"schema_version {SCHEMA_VERSION + 1}" in msg and "\n" not in msg
    d["schema_version"] = "1"
    with pytest.raises(SummaryError, match="schema_version"):
        RunSummary.from_dict(d)
    with pytest.raises(SummaryError, match="version 1 only"):
        RunSummary(harness="in-process", schema_version=0)


def test_wrong_types_and_values_are_refused():
    with pytest.raises(SummaryError, match="'seed': expected an integer"):
        RunSummary(harness="in-process", seed="three")
    with pytest.raises(SummaryError, match="'w2_map_final': expected a number"):
        RunSummary(harness="in-process", w2_map_final="12")
    with pytest.raises(SummaryError, match="'harness'"):
        RunSummary(harness="on-board")
    with pytest.raises(SummaryError, match="'w2_agents_final'"):
        RunSummary(harness="in-process", w2_agents_final={"agent1": "x"})
    with pytest.raises(SummaryError, match="'series.w2_map': 1 values for 2 times"):
        RunSummary(harness="in-process", series={"t_s": [0, 1], "w2_map": [3.0]})
    with pytest.raises(SummaryError, match="top level must be an object"):
        RunSummary.from_dict([1, 2])
    with pytest.raises(SummaryError, match="not valid JSON"):
        RunSummary.from_json("{nope")


def test_unversioned_summaries_written_before_the_schema_still_load():
    # the keys the three writers used before SCHEMA_VERSION 1 (experiments/runio.py,
    # groundstation/monitor.py and onboard/agent.py), verbatim shapes
    in_process = {"method": "d2oc", "seed": 0, "scenario": "landfill", "field": None, "prior": None,
                  "harness": "in-process", "parameters": {"mission": {"steps": 10}},
                  "w2_map_final": 20.0, "w2_coverage_final": 30.0, "w2_agents_final": {"agent1": 21.0},
                  "w2_prior": 35.0, "w2_floor": 2.0,
                  "series": {"t_s": [0.0], "w2_map": [35.0], "w2_coverage": [60.0]},
                  "timings": {"wall_s": 1.0}, "extras": {}}
    s = RunSummary.from_dict(in_process)
    assert s.harness == "in-process" and s.w2_map_final == 20.0 and s.series.coverage_progress == []
    networked = dict(in_process, harness="networked", n_agents=2, faults={}, events=[],
                     mission_start_sim_s=3.0, time_base="mission time: ...")
    assert RunSummary.from_dict(networked).n_agents == 2
    onboard = {"program": "onboard", "sysid": 2, "method": "d2oc", "seed": 1, "parameters": {},
               "flight_stack": "px4", "exit": {"code": 0, "reason": "done", "phase": "done"},
               "steps_done": 5, "steps_total": 5, "transitions": [], "operator_commands": [],
               "merges": [], "trajectory_times_s": [0.0], "counters": {"mission": {}},
               "timings": {"step_ms": None}, "mlp_loss": [[1, 0.5]], "w2_map_final": None, "note": "n"}
    s = RunSummary.from_dict(onboard)
    assert s.harness == "onboard" and s.sysid == 2 and s.mlp_loss == [[1, 0.5]]
    assert RunSummary.from_json(s.to_json()) == s
    with pytest.raises(SummaryError, match="unknown key colour"):
        RunSummary.from_dict(dict(in_process, colour=1))    # even unversioned, no unknown keys
    with pytest.raises(SummaryError, match="'program'"):
        RunSummary.from_dict(dict(onboard, program="gcs"))


def test_the_summary_is_frozen():
    s = _full()
    with pytest.raises(AttributeError):
        s.seed = 5
    assert math.isclose(s.w2_map_final / s.w2_floor, 12.5 / 2.4)
