"""Every CLI refuses bad input with a one-line error naming the bad value: malformed files
(missing, a directory, truncated or corrupt .npz, wrong arrays, NaN / negative / zero-sum
weights, broken or contradictory mission files), out-of-range ports, wrong types and bad
endpoints. Each case must exit with 2 (usage / configuration error), print no traceback, and end
stderr with one error line that names the value.

Most cases are refused while the flags are parsed and checked, before the program opens a port,
starts a thread or spawns a process: those run in this test process, through the same ``main``
that ``python -m`` runs, with stderr captured and the SystemExit code taken (and no thread may
outlive the call). The cases in ``REAL_PROCESS`` need a real process (they open a port or spawn
children before refusing, or are the one case per program that exercises the ``python -m``
entry itself): those run as subprocesses with a timeout, a few at a time."""
from __future__ import annotations

import importlib
import io
import logging
import signal
import subprocess
import sys
import threading
import traceback
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.timeout(900)   # the first case runs every real-process case (fixture `outcomes`)
ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 180     # generous: a loaded 2-core CI box needs ~40 s to import the experiments stack


@pytest.fixture(scope="module")
def bad(tmp_path_factory) -> dict[str, str]:
    """Malformed input files, by name."""
    from onboard.mlp import default_weights_path
    from sim_vehicle.world import default_scenario_path, prior_path_for

    d = tmp_path_factory.mktemp("bad")
    field, prior = default_scenario_path(), prior_path_for(default_scenario_path())
    with np.load(prior) as z:
        pts, w = np.array(z["points"]), np.array(z["weights"])
    out = {"missing": d / "missing.npz", "dir": d / "a_directory.npz"}
    out["dir"].mkdir()
    (d / "truncated.npz").write_bytes(prior.read_bytes()[: prior.stat().st_size // 2])
    (d / "garbage.npz").write_bytes(b"this is not a zip archive at all\n" * 20)
    np.savez(d / "wrong_arrays.npz", foo=np.zeros(3), bar=np.ones((2, 2)))
    for name, ww in (("nan_weights", np.where(np.arange(len(w)) == 3, np.nan, w)),
                     ("negative_weights", np.where(np.arange(len(w)) == 3, -0.5, w)),
                     ("zero_weights", np.zeros_like(w)),
                     ("short_weights", w[:-5])):
        np.savez(d / f"{name}.npz", points=pts, weights=ww)
    np.savez(d / "nan_points.npz", points=np.where(np.arange(pts.size).reshape(pts.shape) == 4, np.nan, pts),
             weights=w)
    with np.load(field) as z:
        fz = {k: np.array(z[k]) for k in z.files}
    np.savez(d / "nan_field.npz", **{**fz, "density": np.where(np.arange(fz["density"].size).reshape(
        fz["density"].shape) == 7, np.nan, fz["density"])})
    wp = default_weights_path()
    (d / "truncated_weights.npz").write_bytes(wp.read_bytes()[: wp.stat().st_size // 3])
    with np.load(wp) as z:
        wz = {k: np.array(z[k]) for k in z.files}
    w0 = wz["w0"].copy()
    w0.flat[0] = np.nan
    np.savez(d / "nan_layer_weights.npz", **{**wz, "w0": w0})
    np.savez(d / "wrong_shape_weights.npz", **{**wz, "w1": wz["w1"][:, :-1]})
    (d / "short.key").write_bytes(b"\x01" * 7)
    (d / "short.key").chmod(0o600)
    (d / "good.key").write_bytes(bytes(range(32)))
    (d / "good.key").chmod(0o600)
    (d / "rundir").mkdir()
    (d / "rundir" / "summary.json").write_text("{not json")
    from comms.missionfile import default_mission_path
    landfill = default_mission_path().read_text().replace(
        '"../../sim_vehicle/world/data/landfill_prior.npz"', f'"{prior}"')
    (d / "mission_malformed.toml").write_text(landfill.replace("\n[origin]", "\n[origin\n", 1))
    (d / "mission_two_areas.toml").write_text(landfill.replace(
        "\n[area]\n", "\n[area]\nbox = { lat_min = 40.579, lat_max = 40.5808, lon_min = -74.19, lon_max = -74.1876 }\n", 1))
    (d / "mission_team3.toml").write_text(landfill.replace("sysids = [1, 2, 3, 4, 5]", "sysids = [1, 2, 3]"))
    (d / "mission_big.toml").write_text(landfill.replace("x_max_m = 200.0", "x_max_m = 400.0"))
    out.update({p.stem: p for p in d.glob("mission_*.toml")})
    out.update({p.stem: p for p in d.glob("*.npz") if p.is_file()})
    from comms.security.keygen import init_keys
    init_keys(d / "keys_no_agent2", (1, 2), vehicles=False)
    (d / "keys_no_agent2" / "agent2.pem").unlink()   # field mode verifies agent 2's kernel blocks with it
    out.update({"short_key": d / "short.key", "good_key": d / "good.key", "rundir": d / "rundir", "d": d,
                "keys_no_agent2": d / "keys_no_agent2"})
    return {k: str(v) for k, v in out.items()}


OB = ["onboard", "--sysid", "1", "--no-zenoh", "--dry-run"]
OBS = OB + ["--estimator", "samples"]   # the sample map's MLP-MeanVar loads --mlp-weights
GSM = ["groundstation", "mission", "--n", "1"]
GS = ["groundstation", "--no-zenoh", "--duration-s", "1"]
# (id, argv after `python -m`, the text the error line must contain); {name} = a file from `bad`
CASES = [
    # --- python -m onboard
    ("onboard-sysid-type", ["onboard", "--sysid", "abc"], "'abc'"),
    ("onboard-sysid-range", ["onboard", "--sysid", "0", "--no-zenoh"], "0"),
    ("onboard-sysid-256", ["onboard", "--sysid", "256", "--no-zenoh"], "256"),
    ("onboard-steps-type", OB + ["--steps", "abc"], "'abc'"),
    ("onboard-steps-negative", OB + ["--steps", "-5"], "-5"),
    ("onboard-dt-nan", OB + ["--dt", "nan"], "nan"),
    ("onboard-agents-zero", OB + ["--agents", "0"], "0"),
    ("onboard-prior-missing", OB + ["--prior", "{missing}"], "missing.npz"),
    ("onboard-prior-dir", OB + ["--prior", "{dir}"], "a_directory.npz"),
    ("onboard-prior-truncated", OB + ["--prior", "{truncated}"], "truncated.npz"),
    ("onboard-prior-garbage", OB + ["--prior", "{garbage}"], "garbage.npz"),
    ("onboard-prior-wrong-arrays", OB + ["--prior", "{wrong_arrays}"], "wrong_arrays.npz"),
    ("onboard-prior-nan", OB + ["--prior", "{nan_weights}"], "nan_weights.npz"),
    ("onboard-prior-nan-points", OB + ["--prior", "{nan_points}"], "nan_points.npz"),
    ("onboard-prior-negative", OB + ["--prior", "{negative_weights}"], "negative_weights.npz"),
    ("onboard-prior-zero-sum", OB + ["--prior", "{zero_weights}"], "zero_weights.npz"),
    ("onboard-prior-size-mismatch", OB + ["--prior", "{short_weights}"], "short_weights.npz"),
    ("onboard-weights-missing", OBS + ["--mlp-weights", "{missing}"], "missing.npz"),
    ("onboard-weights-dir", OBS + ["--mlp-weights", "{dir}"], "a_directory.npz"),
    ("onboard-weights-truncated", OBS + ["--mlp-weights", "{truncated_weights}"], "truncated_weights.npz"),
    ("onboard-weights-garbage", OBS + ["--mlp-weights", "{garbage}"], "garbage.npz"),
    ("onboard-weights-wrong-arrays", OBS + ["--mlp-weights", "{wrong_arrays}"], "wrong_arrays.npz"),
    ("onboard-weights-nan", OBS + ["--mlp-weights", "{nan_layer_weights}"], "nan_layer_weights.npz"),
    ("onboard-weights-shape", OBS + ["--mlp-weights", "{wrong_shape_weights}"], "wrong_shape_weights.npz"),
    ("onboard-weights-kernel", OB + ["--mlp-weights", "{garbage}"], "garbage.npz"),   # unused: refused
    ("onboard-connect-port", OB + ["--connect", "udpin://127.0.0.1:99999"], "99999"),
    ("onboard-connect-port-neg", OB + ["--connect", "udpout://127.0.0.1:-1"], "-1"),
    ("onboard-connect-scheme", OB + ["--connect", "bogus://127.0.0.1:14540"], "bogus://127.0.0.1:14540"),
    ("onboard-connect-no-port", OB + ["--connect", "udpin://127.0.0.1"], "udpin://127.0.0.1"),
    ("onboard-zenoh-port", ["onboard", "--sysid", "1", "--dry-run", "--zenoh-connect", "tcp/127.0.0.1:99999"],
     "99999"),
    ("onboard-field-roster-cert", ["onboard", "--sysid", "1", "--no-ai", "--dry-run", "--field", "--keys-dir",
                                   "{keys_no_agent2}", "--field-agents", "1-2"], "agent2.pem: no such file"),
    ("onboard-signing-key-short", OB + ["--signing-key", "{short_key}"], "short.key"),
    ("onboard-signing-key-missing", OB + ["--signing-key", "{missing}"], "missing.npz"),
    ("onboard-mission-origin-parts", OB + ["--mission-origin", "47.4,8.5"], "47.4,8.5"),
    ("onboard-mission-origin-lat", OB + ["--mission-origin", "95,8.5,488"], "95"),
    ("onboard-mission-origin-type", OB + ["--mission-origin", "north,8.5,488"], "north"),
    ("onboard-mission-missing", OB + ["--mission", "{d}/no_such_mission.toml"], "no_such_mission.toml"),
    ("onboard-mission-malformed", OB + ["--mission", "{mission_malformed}"], "mission_malformed.toml:"),
    ("onboard-mission-two-areas", OB + ["--mission", "{mission_two_areas}"], "set exactly one of polygon, box, box_m"),
    ("onboard-mission-sysid", ["onboard", "--sysid", "4", "--no-zenoh", "--dry-run", "--mission", "{mission_team3}"],
     "--sysid 4 is not in the mission's team"),
    # --- python -m sim_vehicle
    ("sim-n-type", ["sim_vehicle", "--n", "abc"], "'abc'"),
    ("sim-n-zero", ["sim_vehicle", "--n", "0"], "0"),
    ("sim-api-out-port", ["sim_vehicle", "--n", "1", "--api-out-base", "99999"], "99999"),
    ("sim-api-in-port-neg", ["sim_vehicle", "--n", "1", "--api-in-base", "-1"], "-1"),
    ("sim-gcs-out-65536", ["sim_vehicle", "--n", "1", "--gcs-out", "65536"], "65536"),
    ("sim-gcs-out-zero", ["sim_vehicle", "--n", "1", "--gcs-out", "0"], "0"),
    ("sim-port-overflow", ["sim_vehicle", "--n", "3", "--gcs-in-base", "65534"], "65534"),
    ("sim-control-port", ["sim_vehicle", "--n", "1", "--control-port", "70000"], "70000"),
    ("sim-field-missing", ["sim_vehicle", "--n", "1", "--field", "{missing}"], "missing.npz"),
    ("sim-field-dir", ["sim_vehicle", "--n", "1", "--field", "{dir}"], "a_directory.npz"),
    ("sim-field-truncated", ["sim_vehicle", "--n", "1", "--field", "{truncated}"], "truncated.npz"),
    ("sim-field-wrong-arrays", ["sim_vehicle", "--n", "1", "--field", "{wrong_arrays}"], "wrong_arrays.npz"),
    ("sim-field-nan", ["sim_vehicle", "--n", "1", "--field", "{nan_field}"], "nan_field.npz"),
    ("sim-signing-key-short", ["sim_vehicle", "--n", "1", "--signing-key", "{short_key}"], "short.key"),
    ("sim-lockstep-period-ticks", ["sim_vehicle", "--n", "1", "--lockstep", "--lockstep-period-s", "0.21"], "0.21"),
    ("sim-lockstep-period-zero", ["sim_vehicle", "--n", "1", "--lockstep", "--lockstep-period-s", "0"], "0"),
    ("sim-lockstep-grace-zero", ["sim_vehicle", "--n", "1", "--lockstep", "--lockstep-grace-s", "0"], "0"),
    ("sim-lockstep-grace-nan", ["sim_vehicle", "--n", "1", "--lockstep", "--lockstep-grace-s", "nan"], "nan"),
    ("sim-lockstep-expect-type", ["sim_vehicle", "--n", "1", "--lockstep", "--lockstep-expect", "abc"], "'abc'"),
    ("sim-lockstep-expect-over-n", ["sim_vehicle", "--n", "2", "--lockstep", "--lockstep-expect", "3"], "3"),
    ("sim-lockstep-start-timeout-neg", ["sim_vehicle", "--n", "1", "--lockstep", "--lockstep-start-timeout-s", "-1"],
     "-1"),
    ("sim-lockstep-flag-alone", ["sim_vehicle", "--n", "1", "--lockstep-grace-s", "1"], "--lockstep"),
    ("sim-ekf-origin-choice", ["sim_vehicle", "--n", "1", "--ekf-origin", "home"], "home"),
    ("sim-mission-missing", ["sim_vehicle", "--mission", "{d}/no_such_mission.toml"], "no_such_mission.toml"),
    ("sim-mission-malformed", ["sim_vehicle", "--mission", "{mission_malformed}"], "mission_malformed.toml:"),
    ("sim-mission-two-areas", ["sim_vehicle", "--mission", "{mission_two_areas}"], "set exactly one of"),
    ("sim-mission-outside-field", ["sim_vehicle", "--mission", "{mission_big}"], "lies outside --field"),
    # --- python -m comms
    ("comms-listen-port", ["comms", "listen", "--connect", "tcp/127.0.0.1:99999"], "99999"),
    ("comms-listen-port-type", ["comms", "listen", "--connect", "tcp/127.0.0.1:abc"], "abc"),
    ("comms-listen-endpoint", ["comms", "listen", "--connect", "127.0.0.1:7447"], "127.0.0.1:7447"),
    ("comms-listen-summary", ["comms", "listen", "--summary-s", "abc"], "'abc'"),
    ("comms-listen-summary-zero", ["comms", "listen", "--summary-s", "0"], "0"),
    ("comms-seed-port", ["comms", "seed", "--listen", "tcp/127.0.0.1:65536"], "65536"),
    ("comms-seed-lease", ["comms", "seed", "--lease-ms", "abc"], "'abc'"),
    ("comms-keys-agents", ["comms", "keys", "init", "--out", "{d}/keys1", "--agents", "abc"], "abc"),
    ("comms-keys-agents-range", ["comms", "keys", "init", "--out", "{d}/keys2", "--agents", "0-300"], "0-300"),
    ("comms-keys-days", ["comms", "keys", "init", "--out", "{d}/keys3", "--agents", "1-2", "--days", "abc"], "'abc'"),
    ("comms-proxy-port", ["comms", "sign-proxy", "--key", "{good_key}", "--vehicle-listen", "127.0.0.1:99999"],
     "99999"),
    ("comms-proxy-hostport", ["comms", "sign-proxy", "--key", "{good_key}", "--app", "nocolon"], "nocolon"),
    ("comms-proxy-key-short", ["comms", "sign-proxy", "--key", "{short_key}"], "short.key"),
    ("comms-proxy-key-missing", ["comms", "sign-proxy", "--key", "{missing}"], "missing.npz"),
    # --- python -m groundstation (monitor, mission, report, replay)
    ("gs-http-port", GS + ["--http-port", "65536"], "65536"),
    ("gs-http-port-type", GS + ["--http-port", "abc"], "abc"),
    ("gs-mavlink-port-neg", GS + ["--mavlink-port", "-1"], "-1"),
    ("gs-gcs-in-overflow", GS + ["--gcs-in-base", "99999"], "99999"),
    ("gs-zenoh-connect", ["groundstation", "--duration-s", "1", "--zenoh-connect", "tcp/127.0.0.1:99999"], "99999"),
    ("gs-stale-type", GS + ["--stale-after-s", "abc"], "'abc'"),
    ("gs-field-missing", GS + ["--field", "{missing}"], "missing.npz"),
    ("gs-field-truncated", GS + ["--field", "{truncated}"], "truncated.npz"),
    ("gs-field-nan", GS + ["--field", "{nan_field}"], "nan_field.npz"),
    ("gs-prior-nan", GS + ["--prior", "{nan_weights}"], "nan_weights.npz"),
    ("gs-prior-dir", GS + ["--prior", "{dir}"], "a_directory.npz"),
    ("gs-signing-key-short", GS + ["--signing-key", "{short_key}"], "short.key"),
    ("gs-mission-n", ["groundstation", "mission", "--n", "0", "--out", "{d}/m1"], "0"),
    ("gs-mission-n-type", ["groundstation", "mission", "--n", "abc"], "'abc'"),
    ("gs-mission-http-port", ["groundstation", "mission", "--n", "1", "--http-port", "99999", "--out", "{d}/m2"],
     "99999"),
    ("gs-mission-zenoh-port", ["groundstation", "mission", "--n", "1", "--zenoh-port", "0", "--out", "{d}/m3"], "0"),
    ("gs-mission-port-offset", ["groundstation", "mission", "--n", "1", "--port-offset", "60000", "--out", "{d}/m4"],
     "60000"),
    ("gs-mission-steps", ["groundstation", "mission", "--n", "1", "--steps", "-3", "--out", "{d}/m5"], "-3"),
    ("gs-mission-field", ["groundstation", "mission", "--n", "1", "--field", "{garbage}", "--out", "{d}/m6"],
     "garbage"),
    ("gs-mission-prior", ["groundstation", "mission", "--n", "1", "--prior", "{negative_weights}", "--out", "{d}/m7"],
     "negative_weights.npz"),
    ("gs-mission-mission-missing", GSM + ["--mission", "{d}/no_such_mission.toml", "--out", "{d}/m9"],
     "no_such_mission.toml"),
    ("gs-mission-mission-malformed", GSM + ["--mission", "{mission_malformed}", "--out", "{d}/m10"],
     "mission_malformed.toml:"),
    ("gs-mission-mission-two-areas", GSM + ["--mission", "{mission_two_areas}", "--out", "{d}/m11"],
     "set exactly one of"),
    ("gs-mission-mission-outside-field", GSM + ["--mission", "{mission_big}", "--out", "{d}/m12"],
     "lies outside --field"),
    ("gs-mission-kill", ["groundstation", "mission", "--n", "1", "--kill-agent", "x@y", "--out", "{d}/m8"], "x@y"),
    ("gs-report-missing", ["groundstation", "report", "{d}/no_such_run"], "no_such_run"),
    ("gs-report-corrupt", ["groundstation", "report", "{rundir}"], "summary.json"),
    ("gs-replay-missing", ["groundstation", "replay", "{d}/no_such_run", "--exit-at-end"], "no_such_run"),
    ("gs-replay-speed", ["groundstation", "replay", "{rundir}", "--speed", "abc"], "'abc'"),
    ("gs-replay-http-port", ["groundstation", "replay", "{rundir}", "--http-port", "-1"], "-1"),
    # --- python -m experiments (run, paper, ablation, compare, diagnose)
    ("exp-run-steps", ["experiments", "run", "--steps", "abc"], "'abc'"),
    ("exp-run-agents", ["experiments", "run", "--agents", "0"], "0"),
    ("exp-run-comm-loss", ["experiments", "run", "--comm-loss", "1.5"], "1.5"),
    ("exp-run-method", ["experiments", "run", "--method", "nosuch"], "nosuch"),
    ("exp-run-field", ["experiments", "run", "--field", "{truncated}"], "truncated.npz"),
    ("exp-run-field-dir", ["experiments", "run", "--field", "{dir}"], "a_directory.npz"),
    ("exp-run-prior-nan", ["experiments", "run", "--prior", "{nan_weights}"], "nan_weights.npz"),
    ("exp-run-weights", ["experiments", "run", "--method", "d2oc-ai", "--estimator", "samples", "--steps", "2", "--mlp-weights",
                         "{garbage}", "--out", "{d}/e1"], "garbage.npz"),
    ("exp-run-weights-kernel", ["experiments", "run", "--method", "d2oc-ai", "--steps", "2", "--mlp-weights",
                                "{garbage}", "--out", "{d}/e2"], "garbage.npz"),     # unused: refused
    ("exp-run-mission-missing", ["experiments", "run", "--mission", "{d}/no_such_mission.toml"], "no_such_mission.toml"),
    ("exp-run-mission-malformed", ["experiments", "run", "--mission", "{mission_malformed}"], "mission_malformed.toml:"),
    ("exp-run-mission-two-areas", ["experiments", "run", "--mission", "{mission_two_areas}"], "set exactly one of"),
    ("exp-run-mission-outside-field", ["experiments", "run", "--mission", "{mission_big}", "--steps", "2"],
     "lies outside --field"),
    ("exp-paper-mission-missing", ["experiments", "paper", "--mission", "{d}/no_such_mission.toml"],
     "no_such_mission.toml"),
    ("exp-paper-seed", ["experiments", "paper", "--seed", "-1"], "-1"),
    ("exp-ablation-seeds", ["experiments", "ablation", "--seeds", "abc"], "'abc'"),
    ("exp-ablation-field", ["experiments", "ablation", "--fields", "{garbage}", "--seeds", "1", "--steps", "2",
                            "--out", "{d}/a3"], "garbage.npz"),
    ("exp-ablation-weights", ["experiments", "ablation", "--fields", "landfill", "--methods", "d2oc-ai",
                              "--seeds", "1", "--steps", "2", "--mlp-weights", "{truncated_weights}",
                              "--out", "{d}/a4"], "truncated_weights.npz"),
    ("exp-ablation-adaptive", ["experiments", "ablation", "--adaptive", "{{oops", "--out", "{d}/a5"], "--adaptive"),
    ("exp-compare-seeds", ["experiments", "compare", "--seeds", "0"], "0"),
    ("exp-compare-final-cell", ["experiments", "compare", "--final-cell", "abc"], "'abc'"),
    ("exp-compare-field", ["experiments", "compare", "--fields", "{garbage}", "--seeds", "1", "--out", "{d}/c2"],
     "garbage.npz"),
    ("exp-diagnose-steps", ["experiments", "diagnose", "--steps", "0"], "0"),
    ("exp-diagnose-field", ["experiments", "diagnose", "--field", "{truncated}", "--steps", "2"], "truncated.npz"),
    # --- python -m benchmarks
    ("bench-unknown", ["benchmarks", "nosuch"], "nosuch"),
    ("bench-step-repeats", ["benchmarks", "step", "--repeats", "abc"], "'abc'"),
    ("bench-comms-port", ["benchmarks", "comms", "--port", "99999"], "99999"),
    ("bench-mission-n", ["benchmarks", "mission", "--n", "abc"], "'abc'"),
    ("bench-mission-port-offset", ["benchmarks", "mission", "--port-offset", "70000"], "70000"),
    ("bench-security-port", ["benchmarks", "security", "--port", "-1"], "-1"),
    ("bench-sim-speedup-n", ["benchmarks", "sim", "--speedup-n", "abc"], "'abc'"),
    ("bench-mlp-weights", ["benchmarks", "mlp", "--weights", "{garbage}"], "garbage.npz"),
    ("bench-agent-zenoh-port", ["benchmarks", "agent", "--zenoh-port", "99999"], "99999"),
]


REAL_PROCESS = {
    # refused only after a port is open or a child process runs
    "onboard-signing-key-short", "onboard-signing-key-missing",   # the vehicle link is open first
    "gs-zenoh-connect",        # the GCS link's sockets and threads are up first
    "gs-mission-prior",        # the launcher has spawned the Zenoh seed first
    # one case per program (and per mission-file program) through the real `python -m` entry
    "onboard-mission-malformed", "sim-field-nan", "sim-mission-missing", "comms-listen-port",
    "gs-mission-mission-malformed", "exp-run-field", "exp-run-mission-malformed", "bench-unknown",
}
ENTRY = {"onboard": "onboard.cli", "sim_vehicle": "sim_vehicle.__main__", "comms": "comms.__main__",
         "groundstation": "groundstation.cli", "experiments": "experiments.cli", "benchmarks": "benchmarks.__main__"}
"""The ``main(argv)`` that ``python -m <program>`` runs."""
THREAD_GRACE_S = 3.0   # a thread may still be ending (the monitor's --duration-s timer): wait this long

TEST_NAME = "test_bad_input_gives_one_line_error"
PARALLEL = 3     # each case is mostly interpreter start-up: run a few at once


def _run(args: list[str]) -> tuple[int | None, str, str]:
    try:
        r = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True,
                           timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        err = exc.stderr.decode(errors="replace") if isinstance(exc.stderr, bytes) else (exc.stderr or "")
        return None, "", err
    return r.returncode, r.stdout, r.stderr


def _run_in_process(args: list[str]) -> tuple[int | None, str, str]:
    """``python -m args...`` as a call of its ``main`` in this process: (exit code, stdout,
    stderr), stderr holding what the program writes and any WARNING+ log record; an exception
    that escapes ``main`` is printed as the interpreter would (a traceback, exit 1)."""
    main = importlib.import_module(ENTRY[args[0]]).main
    out, err = io.StringIO(), io.StringIO()
    handler = logging.StreamHandler(err)
    handler.setLevel(logging.WARNING)
    root = logging.getLogger()
    signals = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    before = set(threading.enumerate())
    root.addHandler(handler)
    try:
        with redirect_stdout(out), redirect_stderr(err):
            try:
                rc = main(args[1:])
            except SystemExit as exc:
                rc = exc.code if isinstance(exc.code, int) or exc.code is None else 1
                if isinstance(exc.code, str):
                    err.write(exc.code + "\n")
            except BaseException:  # what `python -m` would print
                traceback.print_exc(file=err)
                rc = 1
    finally:
        root.removeHandler(handler)
        for s, h in signals.items():
            signal.signal(s, h)
    for t in set(threading.enumerate()) - before:
        t.join(THREAD_GRACE_S)
    alive = [t.name for t in set(threading.enumerate()) - before if t.is_alive()]
    assert not alive, f"`python -m {' '.join(args)}` left threads running {alive}: it belongs in REAL_PROCESS"
    return (0 if rc is None else rc), out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def outcomes(request, bad) -> dict[str, tuple[int | None, str, str]]:
    """Every selected REAL_PROCESS case run once, as its own subprocess (a few at a time), by case id."""
    from concurrent.futures import ThreadPoolExecutor
    wanted = {it.callspec.id for it in request.session.items
              if getattr(it, "originalname", None) == TEST_NAME and hasattr(it, "callspec")}
    todo = {i: [x.format(**bad) for x in argv] for i, argv, _ in CASES if i in wanted and i in REAL_PROCESS}
    with ThreadPoolExecutor(PARALLEL) as ex:
        futs = {i: ex.submit(_run, args) for i, args in todo.items()}
        return {i: f.result() for i, f in futs.items()}


@pytest.mark.parametrize("case, argv, needle", [pytest.param(i, a, n, id=i) for i, a, n in CASES])
def test_bad_input_gives_one_line_error(case, argv, needle, bad, outcomes):
    rc, out, err = outcomes[case] if case in REAL_PROCESS else _run_in_process([x.format(**bad) for x in argv])
    cmd = "python -m " + " ".join(x.format(**bad) for x in argv)
    needle = needle.format(**bad)
    assert rc is not None, f"`{cmd}` ran on for {TIMEOUT_S} s instead of refusing: {err[-600:]!r}"
    assert "Traceback" not in err, err[-3000:]
    assert rc == 2, f"`{cmd}`: exit {rc}, expected 2\nstdout: {out[-800:]}\nstderr: {err[-1500:]}"
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines, f"`{cmd}`: no error message on stderr"
    last = lines[-1]
    assert "error" in last.lower() and needle in last, \
        f"`{cmd}`: last stderr line does not name {needle!r}: {last!r}\n{err[-1500:]}"


def test_real_process_cases_exist():
    """REAL_PROCESS names only cases of the table, and every program keeps one real `python -m` run."""
    ids = {i for i, _, _ in CASES}
    assert REAL_PROCESS <= ids, REAL_PROCESS - ids
    assert {argv[0] for i, argv, _ in CASES if i in REAL_PROCESS} == set(ENTRY)
