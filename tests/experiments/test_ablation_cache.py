"""The ablation's per-mission cache keys on the code as well as the configuration: a result
cached under one version of the sources that decide a mission is not reused under another."""
from __future__ import annotations

import pytest

from experiments import ablation


def _job(cache_dir) -> dict:
    return {"field": "landfill", "seed": 3, "method": "d2oc", "steps": 40, "eval_every": 20,
            "weights": None, "run_static": False, "cache_dir": str(cache_dir)}


@pytest.fixture
def fake_run(monkeypatch):
    """run_one replaced by a counter (no mission flies); returns the list of jobs it ran."""
    ran: list[dict] = []

    def run_one(job):
        ran.append(dict(job))
        return {**job, "w2_map_final": 10.0 + len(ran)}
    monkeypatch.setattr(ablation, "run_one", run_one)
    return ran


def test_same_code_and_config_reuses_the_cached_result(tmp_path, fake_run, monkeypatch):
    monkeypatch.setattr(ablation, "code_source_hash", lambda: "code-A")
    first = ablation.run_cached(_job(tmp_path))
    again = ablation.run_cached(_job(tmp_path))
    assert len(fake_run) == 1 and again["cached"] is True
    assert again["w2_map_final"] == first["w2_map_final"]


def test_changed_code_hash_invalidates_the_cache(tmp_path, fake_run, monkeypatch):
    monkeypatch.setattr(ablation, "code_source_hash", lambda: "code-A")
    key_a = ablation._job_key({k: v for k, v in _job(tmp_path).items() if k != "cache_dir"})
    ablation.run_cached(_job(tmp_path))
    monkeypatch.setattr(ablation, "code_source_hash", lambda: "code-B")
    key_b = ablation._job_key({k: v for k, v in _job(tmp_path).items() if k != "cache_dir"})
    r = ablation.run_cached(_job(tmp_path))
    assert key_a != key_b
    assert len(fake_run) == 2 and not r.get("cached"), "a result of other code was reused"
    assert r["w2_map_final"] == 12.0
    assert sorted(p.name for p in tmp_path.glob("*.json")) == sorted([key_a + ".json", key_b + ".json"])
    monkeypatch.setattr(ablation, "code_source_hash", lambda: "code-A")   # back: the first entry again
    assert ablation.run_cached(_job(tmp_path))["cached"] is True and len(fake_run) == 2


def test_code_hash_covers_the_sources_that_decide_a_mission(tmp_path, monkeypatch):
    """The hash over a copy of the layout changes with a byte of any covered file, not with
    files outside (tests, docs); the real tree's covered files include core, MLP, world, harness."""
    real = {f.relative_to(ablation.REPO_ROOT).as_posix() for pat in ablation.RESULT_SOURCES
            for f in ablation.REPO_ROOT.glob(pat)}
    for must in ("onboard/core/step.py", "onboard/mlp/meanvar_v1.npz", "sim_vehicle/world/plume.py",
                 "sim_vehicle/world/data/landfill.npz", "comms/schema.py", "experiments/harness.py",
                 "experiments/team.py", "experiments/ai_methods.py", "runfolder/teammap.py"):
        assert must in real, must
    files = {"onboard/core/step.py": b"x = 1\n", "sim_vehicle/world/plume.py": b"y = 2\n",
             "experiments/harness.py": b"z = 3\n", "docs/NOTES.md": b"notes\n"}
    for rel, data in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(data)
    monkeypatch.setattr(ablation, "REPO_ROOT", tmp_path)

    def fresh_hash() -> str:
        monkeypatch.setattr(ablation, "_CODE_HASH", [])
        return ablation.code_source_hash()
    h0 = fresh_hash()
    (tmp_path / "docs/NOTES.md").write_bytes(b"other notes\n")
    assert fresh_hash() == h0
    for rel in ("onboard/core/step.py", "sim_vehicle/world/plume.py", "experiments/harness.py"):
        old = (tmp_path / rel).read_bytes()
        (tmp_path / rel).write_bytes(old + b"# changed\n")
        assert fresh_hash() != h0, rel
        (tmp_path / rel).write_bytes(old)
        assert fresh_hash() == h0
