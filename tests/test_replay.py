"""``gpc replay``: the recording rebuilds the session's policy exactly, and teaches other learners offline."""

import subprocess
import sys

import numpy as np
import pytest

from gpc.registry import load_learner
from viz.inspect import read_session

GPC = [sys.executable, "-m", "gpc"]


def run_gpc(*args, cwd):
    return subprocess.run([*GPC, *args], capture_output=True, text=True, cwd=cwd, timeout=180)


def same_actions(a, b, env_dim, n=500, seed=0):
    states = np.random.default_rng(seed).uniform(-3, 3, (n, env_dim))
    return all(np.array_equal(a.act(s).action, b.act(s).action) for s in states)


@pytest.mark.parametrize("learner, extra", [("gpc", []), ("coach", ["--set", "credit_assignment=3"])])
def test_replay_rebuilds_the_saved_policy_exactly(tmp_path, learner, extra):
    run = run_gpc("teach", "pendulum", "--learner", learner, *extra, "--episodes", "2", "--feedback-rate", "0.3",
                  "--policy-out", "p.npz", "--save", "r.rrd", "--viewer", "none", "--quiet", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    log = read_session(tmp_path / "r.rrd")
    assert log.header["learner"] == learner and log.header["seed"] == 0 and len(log.steps) == 400
    run = run_gpc("replay", "r.rrd", "--policy-out", "q.npz", "--json", cwd=tmp_path)
    assert run.returncode == 0 and "acted otherwise" not in run.stderr, run.stderr
    saved, rebuilt = load_learner(tmp_path / "p.npz"), load_learner(tmp_path / "q.npz")
    assert rebuilt.corrections == saved.corrections == log.corrections > 0
    assert same_actions(saved, rebuilt, 3)


def test_replay_of_a_continued_policy_starts_from_it_and_other_learners_get_the_corrections(tmp_path):
    assert run_gpc("teach", "pendulum", "--episodes", "1", "--feedback-rate", "0.3", "--policy-out", "p.npz",
                   "--no-record", "--quiet", cwd=tmp_path).returncode == 0
    run = run_gpc("teach", "pendulum", "--episodes", "1", "--feedback-rate", "0.3", "--policy-in", "p.npz",
                  "--policy-out", "p.npz", "--save", "r.rrd", "--viewer", "none", "--quiet", "--seed", "1",
                  cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert run_gpc("replay", "r.rrd", "--policy-out", "q.npz", cwd=tmp_path).returncode == 0
    saved, rebuilt = load_learner(tmp_path / "p.npz"), load_learner(tmp_path / "q.npz")
    assert same_actions(saved, rebuilt, 3)
    refused = run_gpc("replay", "r.rrd", "--policy-out", "q.npz", cwd=tmp_path)
    assert refused.returncode == 2 and "pass --overwrite" in refused.stderr
    other = run_gpc("replay", "r.rrd", "--policy-out", "c.npz", "--learner", "coach", cwd=tmp_path)
    assert other.returncode == 0 and "would have acted otherwise" in other.stderr, other.stderr
    coach = load_learner(tmp_path / "c.npz")
    assert coach.name == "coach" and coach.corrections == read_session(tmp_path / "r.rrd").corrections


def test_replay_of_a_paced_session_whose_worker_read_the_learners_factors(tmp_path):
    """A paced session's worker follows the learner's shared factors; a continued policy's starting point is then
    written before the fork, and the recording still rebuilds the saved policy exactly."""
    import tempfile
    from pathlib import Path

    def initial_files():
        return set(Path(tempfile.gettempdir()).glob("gpc-initial-*"))

    assert run_gpc("teach", "pendulum", "--episodes", "1", "--feedback-rate", "0.3", "--policy-out", "p.npz",
                   "--no-record", "--quiet", cwd=tmp_path).returncode == 0
    before = initial_files()
    run = run_gpc("teach", "pendulum", "--episodes", "1", "--feedback-rate", "0.3", "--policy-in", "p.npz",
                  "--policy-out", "p.npz", "--save", "r.rrd", "--viewer", "none", "--quiet", "--seed", "1",
                  "--fps", "400", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert initial_files() <= before  # the starting point's file went with the session
    assert run_gpc("replay", "r.rrd", "--policy-out", "q.npz", cwd=tmp_path).returncode == 0
    saved, rebuilt = load_learner(tmp_path / "p.npz"), load_learner(tmp_path / "q.npz")
    assert rebuilt.corrections == saved.corrections and same_actions(saved, rebuilt, 3)
