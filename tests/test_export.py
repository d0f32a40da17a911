"""``gpc export``: sessions as Minari datasets, with every correction, and back (``gpc replay DATASET``).

In-process (``gpc.app.cli.main``) and on tiny sessions: Minari's own ``load_dataset`` reads what was written, the
environment re-stepped from the stored seeds gives the stored returns, and the policy rebuilt from the dataset is
the one rebuilt from the recording, to the last bit.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import gpc
from gpc.app.cli import main
from gpc.envs import ENVS
from gpc.protocols import Feedback, SessionControl
from viz.inspect import read_session

minari = pytest.importorskip("minari")

STUDY = """
[study]
name = "pilot"
practice_runs = 0
recorded_runs = 1
episodes = 2
max_steps = 15
questionnaire = false
[[condition]]
env = "pendulum"
learner = "gpc"
[[condition]]
env = "pendulum"
learner = "coach"
"""


def run(capsys, *argv):
    """``gpc ARGV`` in this process: (exit code, stdout, stderr)."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err, message):
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("gpc: error:") and message in lines[0], err


def same_policy(a: Path, b: Path) -> bool:
    """The two policy files hold the same arrays, bit for bit."""
    x, y = np.load(a), np.load(b)
    return sorted(x.files) == sorted(y.files) and all(
        x[k].dtype == y[k].dtype and x[k].shape == y[k].shape and x[k].tobytes() == y[k].tobytes() for k in x.files)


def leftovers(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() else []


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A tiny Pendulum session taught by the oracle (its episodes end at the env's time limit): its recording and
    saved policy."""
    folder = tmp_path_factory.mktemp("session")
    code = main(["teach", "pendulum", "--episodes", "2", "--feedback-rate", "0.2", "--seed", "3", "--policy-out",
                 str(folder / "p.npz"), "--save", str(folder / "r.rrd"), "--viewer", "none", "--map-size", "8",
                 "--quiet"])
    assert code == 0
    return folder


def test_a_session_round_trips_through_minari(session, tmp_path, capsys, monkeypatch):
    out = tmp_path / "datasets"
    code, printed, err = run(capsys, "export", session / "r.rrd", "--minari", "gpc/pendulum/oracle-v0", "--out", out,
                             "--json", "--author", "A. Teacher")
    assert code == 0, err
    summary = json.loads(printed)
    log = read_session(session / "r.rrd")
    assert summary["steps"] == len(log.steps) and summary["corrections"] == log.corrections > 0
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))
    dataset = minari.load_dataset("gpc/pendulum/oracle-v0")
    assert dataset.total_episodes == 2 and dataset.total_steps == len(log.steps) == 400
    meta = dataset.storage.metadata
    run_meta = meta["gpc"]["runs"][0]
    assert run_meta["learner"] == "gpc" and run_meta["seed"] == 3 and run_meta["name"] == "r.rrd"
    assert run_meta["header"]["config"] == log.header["config"] and meta["gpc"]["gpc_version"] == gpc.__version__
    assert run_meta["teacher"]["kind"] == "oracle" and "γ 0.2" in run_meta["teacher"]["described"]
    assert meta["author"] == {"A. Teacher"} and meta["algorithm_name"] == "gpc"
    # the actions replayed in the environment from the stored seeds give the stored observations and returns
    env = dataset.recover_environment()
    episodes, corrected, states, actions, hs = log.split()
    ends = set()
    rows = []
    for episode, info in zip(dataset.iterate_episodes(), dataset.storage.get_episode_metadata(range(2)), strict=True):
        T = len(episode)
        assert episode.observations.shape[0] == T + 1 and all(len(v) == T + 1 for v in episode.infos.values())
        observation, _ = env.reset(seed=info["seed"])
        assert np.array_equal(observation, episode.observations[0])
        ret = 0.0
        for t, action in enumerate(episode.actions):
            observation, reward, terminated, truncated, _ = env.step(action)
            ret += reward
            assert np.array_equal(observation, episode.observations[t + 1])
        assert ret == info["return"] == pytest.approx(float(episode.rewards.sum()))
        assert bool(episode.terminations[-1] or episode.truncations[-1]) and not episode.terminations[:-1].any()
        ends.add(info["ended"])
        rows.append(np.column_stack([episode.observations[:-1], episode.infos["policy_action"][1:],
                                     episode.infos["h"][1:]]))
    env.close()
    assert ends == {"truncated"}  # by the env's time limit
    # the infos hold every correction the recording holds, with its rate and source
    table = np.concatenate(rows)
    assert np.array_equal(table, np.column_stack([states, actions, hs]))
    infos = {k: np.concatenate([e.infos[k][1:] for e in dataset.iterate_episodes()]) for k in ("h", "corrected",
             "learning_rate", "source", "step", "policy_std", "human_std")}
    assert np.array_equal(infos["step"], log.steps) and np.array_equal(infos["corrected"], corrected)
    assert np.array_equal(np.isfinite(infos["learning_rate"]), hs != 0) and (infos["learning_rate"][hs != 0] > 0).all()
    assert np.array_equal(infos["source"], np.where(hs != 0, 1, 0))  # the oracle
    assert np.isfinite(infos["policy_std"]).all() and np.isfinite(infos["human_std"]).all()
    # the dataset rebuilds the policy the recording rebuilds, bit for bit, and the session's own
    assert run(capsys, "replay", session / "r.rrd", "--policy-out", tmp_path / "from-recording.npz")[0] == 0
    code, _, err = run(capsys, "replay", "gpc/pendulum/oracle-v0", "--policy-out", tmp_path / "from-dataset.npz")
    assert code == 0 and "acted otherwise" not in err, err
    assert same_policy(tmp_path / "from-recording.npz", tmp_path / "from-dataset.npz")
    assert same_policy(session / "p.npz", tmp_path / "from-dataset.npz")
    # its folder works as well as its id, and another learner can learn from its corrections
    folder = out / "gpc" / "pendulum" / "oracle-v0"
    assert run(capsys, "replay", folder, "--policy-out", tmp_path / "again.npz")[0] == 0
    assert same_policy(tmp_path / "from-dataset.npz", tmp_path / "again.npz")
    code, _, err = run(capsys, "replay", folder, "--policy-out", tmp_path / "coach.npz", "--learner", "coach")
    assert code == 0 and "would have acted otherwise" in err


def test_a_study_folder_is_one_dataset_with_the_run_in_each_episode(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "pilot.toml").write_text(STUDY)
    code, _, err = run(capsys, "study", "run", "pilot.toml", "--participant", "P1", "--out", "results", "--teacher",
                       "oracle", "--map-size", "8")
    assert code == 0, err
    runs = sorted((tmp_path / "results" / "P1").glob("*/run.json"))
    assert len(runs) == 2
    code, printed, err = run(capsys, "export", "results/P1", "--minari", "pilot/pendulum/P1-v0", "--out", "ds",
                             "--json")
    assert code == 0, err
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "ds"))
    dataset = minari.load_dataset("pilot/pendulum/P1-v0")
    names = [r["name"] for r in dataset.storage.metadata["gpc"]["runs"]]
    assert names == [p.parent.name for p in runs] and dataset.total_episodes == 4
    episodes = list(dataset.storage.get_episode_metadata(range(4)))
    assert [e["run"] for e in episodes] == [names[0]] * 2 + [names[1]] * 2
    assert {e["session"]["participant"] for e in episodes} == {"P1"}
    assert {e["ended"] for e in episodes} == {"session"}  # the protocol's max_steps: for Minari a truncation
    assert all(e.truncations[-1] and not e.terminations.any() for e in dataset.iterate_episodes())
    stored = {p.parent.name: json.loads(p.read_text()) for p in runs}
    # the study's header names its learner by its blind label; the dataset by the learner itself
    assert [r["learner"] for r in dataset.storage.metadata["gpc"]["runs"]] == [stored[n]["learner"] for n in names]
    assert {e["session"]["label"] for e in episodes} == {stored[n]["label"] for n in names}
    # one run of several is chosen by name, and rebuilds the policy the study saved
    code, _, err = run(capsys, "replay", "pilot/pendulum/P1-v0", "--policy-out", "q.npz")
    one_line(err, "choose one with --run NAME")
    for name in names:
        assert run(capsys, "replay", "pilot/pendulum/P1-v0", "--run", name, "--policy-out", f"{name}.npz")[0] == 0
        assert same_policy(tmp_path / f"{name}.npz", tmp_path / "results" / "P1" / name / "policy.npz")


class ScriptedPerson:
    """A person who asks for more of the second action every fifth step."""

    def __init__(self):
        self.control = SessionControl()
        self.steps = 0

    def reset(self, seed=None):
        pass

    def advise(self, state, action):
        self.steps += 1
        return Feedback(np.array([0, 1 if self.steps % 5 == 0 else 0]))

    def close(self):
        pass


def test_who_gave_each_correction_of_a_mixed_teacher_is_kept(tmp_path, capsys):
    from teachers import OracleTeacher
    from teachers.keyboard import MixedTeacher
    from viz.worker import BackgroundDashboard, DashboardOptions

    env = gpc.make_env("lunarlander")
    learner = gpc.make_learner("gpc", env)
    teacher = MixedTeacher(OracleTeacher.for_env("lunarlander", env, feedback_rate=0.05, seed=1), ScriptedPerson())
    dashboard = BackgroundDashboard(ENVS["lunarlander"], DashboardOptions(
        save=tmp_path / "m.rrd", map_size=8, session={"teacher": "mixed", "learner": "gpc"}))
    history = gpc.teach(env, learner, teacher, 1, seed=1, observers=[dashboard])
    env.close()
    given = {c.step: c.sources for c in history.corrections}
    assert {"person", "oracle"} <= {s for sources in given.values() for s in sources}
    code, _, err = run(capsys, "export", tmp_path / "m.rrd", "--minari", "gpc/lunarlander/mixed-v1", "--out",
                       tmp_path / "ds")
    assert code == 0 and "does not say who gave" not in err, err
    episode = minari.MinariDataset(tmp_path / "ds" / "gpc" / "lunarlander" / "mixed-v1" / "data")[0]
    codes = {"": 0, "oracle": 1, "person": 2}
    expected = np.array([[codes[s] for s in given[int(step)]] if int(step) in given else [0, 0]
                         for step in episode.infos["step"][1:]])
    assert np.array_equal(episode.infos["source"][1:], expected)
    assert episode.terminations[-1] and len(episode) == history.episodes[0].steps  # the lander came down


def test_an_existing_dataset_is_replaced_only_with_overwrite(session, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ds"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))  # Minari's datasets folder, without --out
    assert run(capsys, "export", session / "r.rrd", "--minari", "gpc/pendulum/twice-v0")[0] == 0
    data = out / "gpc" / "pendulum" / "twice-v0" / "data" / "main_data.hdf5"
    stamp = data.stat().st_mtime_ns
    code, _, err = run(capsys, "export", session / "r.rrd", "--minari", "gpc/pendulum/twice-v0")
    one_line(err, "exists")
    assert code == 2 and "--overwrite" in err and data.stat().st_mtime_ns == stamp
    before = leftovers(out)
    code, _, err = run(capsys, "export", session / "r.rrd", "--minari", "gpc/pendulum/twice-v0", "--overwrite",
                       "--description", "again")
    assert code == 0, err
    assert leftovers(out) == before  # replaced in place: no copy, no hidden partial or replaced folder
    assert minari.MinariDataset(data.parent).storage.metadata["description"] == "again"


def log_less_recording(path: Path) -> Path:
    import rerun as rr

    rec = rr.RecordingStream("not-a-session")
    rec.save(str(path))
    rec.log("curves/return", rr.Scalars(1.0))
    rec.flush()
    rec.disconnect()
    return path


@pytest.mark.parametrize("case, message", [
    ("no log", "holds no session log"),
    ("bad id", "expects a Minari dataset id"),
    ("no version", "it has no version"),
    ("no recording", "no such recording"),
    ("other states", "does not reach the recorded state"),
    ("other learner", "acted otherwise than the session"),
    ("no minari", 'pip install "gpc[minari]"'),
])
def test_bad_input_is_one_line_and_leaves_nothing(session, tmp_path, capsys, monkeypatch, case, message):
    recording = session / "r.rrd"
    dataset = "gpc/pendulum/bad-v0"
    if case == "no log":
        recording = log_less_recording(tmp_path / "x.rrd")
    elif case == "bad id":
        dataset = "gpc/cart pole/bad-v0"
    elif case == "no version":
        dataset = "gpc/pendulum/bad"
    elif case == "no recording":
        recording = tmp_path / "missing.rrd"
    elif case == "other states":  # a session re-stepped from other seeds is not the recorded one
        monkeypatch.setattr("gpc.app.datasets.episode_seed", lambda seed, episode, role=0: 12345 + episode)
    elif case == "other learner":  # a learner that is not the session's does not act as it did
        monkeypatch.setattr("gpc.app.replay._session_learner",
                            lambda log, env: gpc.make_learner("gpc", env, adaptive_rate=False))
    elif case == "no minari":
        monkeypatch.setitem(sys.modules, "minari", None)
    code, _, err = run(capsys, "export", recording, "--minari", dataset, "--out", tmp_path / "ds")
    assert code == 2
    one_line(err, message)
    assert leftovers(tmp_path / "ds") == []


def test_an_interrupted_export_leaves_nothing_behind(session, tmp_path, capsys, monkeypatch):
    def interrupted(staged, target):
        raise KeyboardInterrupt

    monkeypatch.setattr("gpc.app.datasets._swap_in", interrupted)
    code, _, err = run(capsys, "export", session / "r.rrd", "--minari", "gpc/pendulum/cut-v0", "--out",
                       tmp_path / "ds")
    assert code == 130 and "interrupted" in err
    assert leftovers(tmp_path / "ds") == []


def test_replay_names_what_it_cannot_find(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "none"))
    code, _, err = run(capsys, "replay", "gpc/pendulum/absent-v0", "--policy-out", tmp_path / "p.npz")
    assert code == 2
    one_line(err, "no Minari dataset gpc/pendulum/absent-v0")
    assert not (tmp_path / "none").exists()  # a look-up that finds nothing makes no folder
    (tmp_path / "folder").mkdir()
    code, _, err = run(capsys, "replay", tmp_path / "folder", "--policy-out", tmp_path / "p.npz")
    assert code == 2
    one_line(err, "not a Minari dataset")
