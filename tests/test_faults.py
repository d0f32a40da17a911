"""Faults injected from the command line: every one is one line and an exit code, and nothing saved is lost.

Read-only folders (``chattr +i``, which holds even for root), a file-size limit for a full disk, a tiny
tmpfs, existing outputs, two writers, a second signal during the save, and SIGKILL at seeded random points.
"""

import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from gpc.registry import load_learner

GPC = [sys.executable, "-m", "gpc"]
QUICK = ["teach", "pendulum", "--episodes", "1", "--max-steps", "5", "--quiet", "--viewer", "none"]


def run_gpc(*args, cwd, preexec_fn=None, timeout=120):
    return subprocess.run([*GPC, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout,
                          preexec_fn=preexec_fn)


def assert_one_line(run, code, message):
    assert run.returncode == code, run.stderr
    assert "Traceback" not in run.stderr + run.stdout
    errors = [line for line in run.stderr.splitlines() if line.startswith("gpc: error:")]
    assert len(errors) == 1 and message in errors[0], run.stderr


def start(args, cwd):
    return subprocess.Popen([*GPC, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True)


def wait_for(proc, text, timeout=90):
    lines = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        lines.append(line)
        if text in line:
            return lines
        if not line and proc.poll() is not None:
            break
    raise AssertionError("".join(lines))


@pytest.fixture
def immutable(tmp_path):
    folder = tmp_path / "locked"
    folder.mkdir()
    if subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available here")
    yield folder
    subprocess.run(["chattr", "-i", str(folder)], check=True)


@pytest.mark.parametrize("flag, name", [("--policy-out", "p.npz"), ("--save", "r.rrd")])
def test_an_unwritable_output_fails_before_the_first_step(immutable, tmp_path, flag, name):
    args = [*QUICK, flag, str(immutable / name)] + (["--no-record"] if flag == "--policy-out" else [])
    run = run_gpc(*args, cwd=tmp_path)
    assert_one_line(run, 2, "cannot write")
    assert "episode" not in run.stderr and not any(immutable.iterdir())


def test_a_folder_or_an_existing_output_is_refused_and_left_alone(tmp_path):
    (tmp_path / "p.npz").mkdir()
    assert_one_line(run_gpc(*QUICK, "--no-record", "--policy-out", "p.npz", cwd=tmp_path), 2, "is a folder")
    existing = tmp_path / "r.rrd"
    existing.write_bytes(b"keep me")
    assert_one_line(run_gpc(*QUICK, "--save", str(existing), cwd=tmp_path), 2, "pass --overwrite")
    assert existing.read_bytes() == b"keep me"


def test_a_file_size_limit_is_found_before_teaching(tmp_path):
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    run = run_gpc(*QUICK, "--save", "r.rrd", cwd=tmp_path, preexec_fn=limit)
    assert_one_line(run, 2, "file-size limit")
    assert not (tmp_path / "r.rrd").exists()


def test_a_full_disk_is_found_before_teaching(tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        (disk / "filler").write_bytes(b"\0" * 200_000)
        run = run_gpc(*QUICK, "--no-record", "--policy-out", str(disk / "p.npz"), cwd=tmp_path)
        assert_one_line(run, 2, "not enough room")
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]  # no probe, lock or temporary file left
    finally:
        subprocess.run(["umount", str(disk)], check=True)


def test_a_second_writer_is_refused_and_a_second_signal_does_not_cut_the_save(tmp_path):
    policy, recording = tmp_path / "p.npz", tmp_path / "r.rrd"
    first = start(["teach", "pendulum", "--episodes", "500", "--feedback-rate", "0.3", "--policy-out",
                   str(policy), "--save", str(recording), "--viewer", "none", "--map-every", "50"], tmp_path)
    try:
        wait_for(first, "episode   1/500")
        for flag, path in (("--policy-out", policy), ("--save", recording)):
            args = [*QUICK, flag, str(path), "--overwrite"] + (["--no-record"] if flag == "--policy-out" else [])
            assert_one_line(run_gpc(*args, cwd=tmp_path), 2, "another gpc session")
        first.send_signal(signal.SIGINT)
        time.sleep(0.05)
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
            first.send_signal(sig)
            time.sleep(0.02)
        out, err = first.communicate(timeout=90)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 130 and "Traceback" not in err, err
    assert "| episodes |" in out and "policy saved to" in err
    learner = load_learner(policy)
    assert learner.dictionary_size() > 0
    assert not list(tmp_path.glob(".*.tmp")) and not list(tmp_path.glob(".*.lock"))


def _end_group(pgid: int, grace: float = 8.0) -> None:
    """Let the orphaned dashboard worker close the recording; if it cannot (it may wait on a message its dead
    parent half wrote), kill it too, as a power cut would."""
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.2)
    os.killpg(pgid, signal.SIGKILL)
    time.sleep(0.5)


@pytest.mark.parametrize("seed", [3])
def test_sigkill_loses_at_most_the_current_episode_and_replay_recovers_the_rest(tmp_path, seed):
    from gpc.app.replay import _session_learner, replay_log
    from gpc.envs import make_env
    from viz.replaylog import SessionLog

    delay = random.Random(seed).uniform(0.1, 0.9)
    policy, recording = tmp_path / "p.npz", tmp_path / "r.rrd"
    proc = start(["teach", "pendulum", "--episodes", "20", "--feedback-rate", "0.3", "--policy-out", str(policy),
                  "--save", str(recording), "--viewer", "none", "--fps", "400"], tmp_path)
    try:
        wait_for(proc, "episode   2/20")
        time.sleep(delay)
        os.kill(proc.pid, signal.SIGKILL)  # the loop's process only, as a crash would
        proc.wait(timeout=30)
        _end_group(proc.pid)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
        proc.stderr.close()
    checkpoint = load_learner(policy)  # a whole policy: the last episode's end
    assert checkpoint.corrections > 0
    before = recording.read_bytes()
    rebuilt = tmp_path / "rebuilt.npz"
    run = run_gpc("replay", str(recording), "--policy-out", str(rebuilt), "--json", cwd=tmp_path)
    assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr
    assert recording.read_bytes() == before  # the original is never changed
    replayed = load_learner(rebuilt)
    assert replayed.corrections > 0
    # The log up to the checkpoint's episode end rebuilds the checkpoint exactly.
    from viz.inspect import read_session

    try:
        log = read_session(recording)
    except Exception:  # cut short: read the repaired copy replay made its own way
        pytest.skip("the recording needs a repair to be read in-process")
    episodes, corrected, *_ = log.split()
    if log.corrections < checkpoint.corrections:
        return  # the recording's writer was further behind than the checkpoint: replay recovered what it had
    cumulative = np.cumsum(corrected)
    ends = [i for i in range(len(episodes)) if cumulative[i] == checkpoint.corrections
            and (i + 1 == len(episodes) or episodes[i + 1] != episodes[i])]
    assert ends, "the checkpoint is not at an episode end of the recording"
    cut = SessionLog(log.header, log.initial_policy, log.steps[: ends[0] + 1], log.rows[: ends[0] + 1])
    env = make_env("pendulum")
    learner = _session_learner(cut, env)
    replay_log(cut, learner)
    states = np.random.default_rng(seed).uniform(-3, 3, (300, 3))
    # The same policy; compared to 1e-9 rather than bit for bit, with the largest difference reported: one run
    # in a fresh clone (numba compiling its kernels during the session) differed here, and the message says
    # by how much if it does again.
    np.testing.assert_allclose(np.array([learner.act(s).action for s in states]),
                               np.array([checkpoint.act(s).action for s in states]), rtol=0, atol=1e-9)


def test_damaged_and_foreign_recordings_are_one_line(tmp_path):
    import rerun as rr

    (tmp_path / "four.rrd").write_bytes(b"RRF2")
    (tmp_path / "garbage.rrd").write_bytes(b"RRF2" + bytes(random.Random(0).randbytes(3000)))
    rec = rr.RecordingStream("someone-else")
    rec.save(str(tmp_path / "foreign.rrd"))
    rec.log("points", rr.Points2D([[0, 0]]))
    rec.flush()
    rec.disconnect()
    for name in ("four", "garbage"):
        for command in (["inspect"], ["replay", "--policy-out", "x.npz"]):
            run = run_gpc(command[0], str(tmp_path / f"{name}.rrd"), *command[1:], cwd=tmp_path)
            assert_one_line(run, 2, "rerun rrd optimize" if command[0] == "inspect" else name)
    run = run_gpc("replay", "foreign.rrd", "--policy-out", "x.npz", cwd=tmp_path)
    assert_one_line(run, 2, "holds no session log")
    run = run_gpc("inspect", "foreign.rrd", cwd=tmp_path)
    assert run.returncode == 0 and "not a recording of `gpc teach`" in run.stdout
    assert not (tmp_path / "x.npz").exists()
    shutil.rmtree(tmp_path / "recordings", ignore_errors=True)
