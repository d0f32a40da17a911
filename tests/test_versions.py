"""Recordings last across Rerun versions: a recording of rerun-sdk 0.41 (tests/fixtures) still opens and replays."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gpc.registry import load_learner
from viz.inspect import read_session, summarize
from viz.versions import compatibility, installed_version, recording_version

FIXTURES = Path(__file__).parent / "fixtures"
FIXTURE = FIXTURES / "pendulum-rerun-0.41.rrd"
EXPECTED = json.loads((FIXTURES / "pendulum-rerun-0.41.policy.json").read_text())


def run_gpc(*args, cwd):
    return subprocess.run([sys.executable, "-m", "gpc", *args], capture_output=True, text=True, cwd=cwd, timeout=180)


def test_a_recording_states_the_rerun_version_that_made_it(tmp_path):
    import rerun as rr

    assert recording_version(FIXTURE) == (0, 41, 0)
    assert EXPECTED["made_with"]["rerun-sdk"] == "0.41.0"
    assert installed_version()[:2] == tuple(int(v) for v in rr.__version__.split(".")[:2])
    old = compatibility(FIXTURE)
    assert old.action == "migrate" and "made with Rerun 0.41.0" in old.note and "migrated copy" in old.note
    import gpc
    from gpc.envs import ENVS
    from teachers import OracleTeacher
    from viz import RerunDashboard
    from viz.blueprint import make_blueprint
    from viz.replaylog import ReplayLog
    from viz.stream import Sinks, open_stream

    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("gpc", env)
    rec = open_stream(Sinks(save=tmp_path / "new.rrd"), make_blueprint(ENVS["pendulum"], 1, map_size=8))
    observers = [RerunDashboard(ENVS["pendulum"], rec, map_size=8), ReplayLog(rec, ENVS["pendulum"])]
    gpc.teach(env, learner, OracleTeacher.for_env("pendulum", env, feedback_rate=0.3, seed=0), 1, seed=0,
              observers=observers[::-1], max_steps=30)  # the log's last rows are sent before the dashboard closes
    env.close()
    summary = summarize(tmp_path / "new.rrd")
    assert summary["rerun"]["sdk_in_header"] == rr.__version__ == summary["rerun"]["made_with"]
    assert summary["rerun"]["action"] == "same" and summary["rerun"]["note"] == ""
    (tmp_path / "odd.rrd").write_bytes(FIXTURE.read_bytes()[:4] + bytes([0, 255, 0, 0]) + FIXTURE.read_bytes()[8:])
    newer = compatibility(tmp_path / "odd.rrd")  # a header from a newer Rerun than this one: read as it is
    assert newer.action == "as is" and "newer than this" in newer.note


def test_gpc_inspect_says_the_recording_is_from_another_version_and_what_it_did(tmp_path):
    before = FIXTURE.read_bytes()
    run = run_gpc("inspect", str(FIXTURE), cwd=tmp_path)
    assert run.returncode == 0 and "Traceback" not in run.stderr and run.stderr == "", run.stderr
    line = next(line for line in run.stdout.splitlines() if line.startswith("  rerun "))
    assert "made with Rerun 0.41.0, read with 0.47" in line and "through a migrated copy (the file is unchanged" in line
    assert "  episodes     3" in run.stdout and "corrections  68 (68 feedback events)" in run.stdout
    assert "replay       yes" in run.stdout
    data = summarize(FIXTURE)  # what `gpc inspect --json` prints
    assert data["rerun"]["made_with"] == "0.41.0" and data["rerun"]["action"] == "migrate"
    assert data["rerun"]["sdk_in_header"] is None  # gpc's own header did not say it then
    assert FIXTURE.read_bytes() == before and not list(FIXTURES.glob("*.backup.rrd"))  # the file is left alone


def test_gpc_replay_rebuilds_the_0_41_sessions_policy_to_the_last_bit(tmp_path):
    run = run_gpc("replay", str(FIXTURE), "--policy-out", "p.npz", "--json", cwd=tmp_path)
    assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr
    assert "made with Rerun 0.41.0" in run.stderr and "acted otherwise" not in run.stderr
    result = json.loads(run.stdout.splitlines()[0])
    assert result["action_mismatches"] == 0 and result["corrections"] == EXPECTED["corrections"] == 68
    learner = load_learner(tmp_path / "p.npz")
    assert learner.corrections == EXPECTED["corrections"]
    assert learner.dictionary_size() == EXPECTED["dictionary_size"]
    for state, action, policy_std, human_std in zip(EXPECTED["states"], EXPECTED["action"], EXPECTED["policy_std"],
                                                    EXPECTED["human_std"], strict=True):
        acted = learner.act(np.array([float.fromhex(v) for v in state]))
        assert [float(v).hex() for v in acted.action] == action
        assert [float(v).hex() for v in acted.policy_std] == policy_std
        assert [float(v).hex() for v in acted.human_std] == human_std


def test_a_recording_of_a_build_that_rounded_otherwise_replays_to_rounding_and_says_so(tmp_path, monkeypatch,
                                                                                          capsys):
    """A build whose kernels summed in another order (fast-math reassociation, before 0.1.0's kernels dropped
    it) recorded actions that differ from a replay's in the last bits: that is rounding, not a lost step."""
    from gpc.app import replay
    from gpc.app.cli import main

    real = replay.replay_log

    def rounded(log, learner, check_actions=True, observe=None):
        rows = log.rows.reshape(-1, 2 + 3 + 2).copy()  # Pendulum: episode, corrected, 3 states, action, h
        step = int(np.flatnonzero(rows[:, 1] == 0)[0])  # a step without a correction: only its action is off
        rows[step, 5] = np.nextafter(rows[step, 5], np.inf)  # by one ulp
        log.rows = rows
        return real(log, learner, check_actions, observe)

    monkeypatch.setattr(replay, "replay_log", rounded)
    assert main(["replay", str(FIXTURE), "--policy-out", str(tmp_path / "p.npz"), "--json"]) == 0
    out, err = capsys.readouterr()
    result = json.loads(out.splitlines()[0])
    assert result["action_mismatches"] >= 1 and 0 < result["action_max_difference"] < 1e-12
    assert "rounding, not a lost step" in err and "acted otherwise" not in err


def test_an_older_recording_that_cannot_be_migrated_is_one_line(tmp_path, monkeypatch):
    """`rerun rrd migrate` failing (here: not there) is a clear error naming the version, not a traceback."""
    import viz.versions
    from viz.inspect import RecordingError

    copy = tmp_path / "old.rrd"
    copy.write_bytes(FIXTURE.read_bytes())
    monkeypatch.setattr(viz.versions, "rerun_executable", lambda: str(tmp_path / "no-such-rerun"))
    monkeypatch.setattr(viz.versions, "_COPIES", {})
    with pytest.raises(RecordingError, match=r"made with Rerun 0\.41\.0.*open it with rerun-sdk 0\.41") as caught:
        summarize(copy)
    assert "\n" not in str(caught.value)
    monkeypatch.undo()
    log = read_session(copy)  # with the real `rerun`: read through a migrated copy, and said so
    assert log.corrections == 68 and any("migrated copy" in note for note in log.notes)


def test_a_damaged_file_whose_header_names_an_older_version_still_gets_the_repair_hint(tmp_path):
    import random

    from viz.inspect import RecordingError

    path = tmp_path / "garbage.rrd"
    path.write_bytes(b"RRF2" + bytes([0, 30, 0, 0]) + random.Random(0).randbytes(3000))
    with pytest.raises(RecordingError, match="made with Rerun 0.30.0.*rerun rrd optimize") as caught:
        summarize(path)
    assert "\n" not in str(caught.value)
