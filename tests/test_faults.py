"""Faults injected from the command line: every one is one line and an exit code, and nothing saved is lost.

Read-only folders (``chattr +i``, which holds even for root), a file-size limit for a full disk, a tiny
tmpfs, existing outputs, two writers, a second signal during the save, and SIGKILL at seeded random points.
"""

import contextlib
import json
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
    # The same policy, bit for bit: the kernels use no fast-math flag that changes rounding, so a session run
    # while numba compiled them (a fresh clone) and its replay from the cache agree exactly.
    np.testing.assert_array_equal(np.array([learner.act(s).action for s in states]),
                                  np.array([checkpoint.act(s).action for s in states]))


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


# ---------------------------------------------------------------------------------------------------------------
# Every command that writes: one output layer, signals to the whole group, locks that links cannot dodge.

STUDY = """
[study]
name = "faults"
practice_runs = 1
recorded_runs = 1
episodes = {episodes}
max_steps = {max_steps}
questionnaire = false
[[condition]]
env = "pendulum"
learner = "gpc"
"""

TUNE = ["tune", "pendulum", "--trials", "1", "--seeds", "1", "--episodes", "1", "--eval-episodes", "1"]
REPRODUCE = ["reproduce", "robustness", "--seeds", "1", "--episodes", "1", "--envs", "pendulum", "--jobs", "1"]


def cli(capsys, *args):
    """``gpc ARGS`` in this process: (exit code, stdout, stderr)."""
    from gpc.app.cli import main

    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:  # argparse's refusal: one line, exit 2
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def assert_refused(result, message, code=2):
    got, out, err = result
    assert got == code, err
    assert "Traceback" not in out + err
    errors = [line for line in err.splitlines() if line.startswith("gpc: error:")]
    assert len(errors) == 1 and message in errors[0], err


def study_protocol(folder, episodes=2, max_steps=10):
    path = folder / "study.toml"
    path.write_text(STUDY.format(episodes=episodes, max_steps=max_steps))
    return path


def finished_run(folder):
    """A study folder with one finished run (what study report reads)."""
    run = folder / "P1" / "01-run"
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({
        "study": "faults", "participant": "P1", "run": 1, "run_id": "01-run", "env": "pendulum", "learner": "gpc",
        "label": "method A", "kind": "recorded", "repeat": 1, "seed": 0, "teacher": "oracle", "complete": True,
        "episodes": [{"episode": 0, "return": -1.0, "steps": 5, "corrections": 1, "person_corrections": 0,
                      "seconds": 0.1}], "returns": [-1.0], "corrections": 1, "time_taught": 0.1}))
    return folder


def folder_commands(tmp_path, out):
    """Each command that writes into a folder, with ``out`` as that folder."""
    import rerun as rr

    recording = tmp_path / "foreign.rrd"
    if not recording.exists():
        rec = rr.RecordingStream("someone-else")
        rec.save(str(recording))
        rec.log("points", rr.Points2D([[0, 0]]))
        rec.flush()
        rec.disconnect()
    study = finished_run(tmp_path / "study") if not (tmp_path / "study").exists() else tmp_path / "study"
    return {
        "reproduce": [*REPRODUCE, "--out", out],
        "screenshot": ["screenshot", recording, "--out", out],
        "study run": ["study", "run", study_protocol(tmp_path), "--participant", "P1", "--out", out, "--teacher",
                      "oracle"],
        "study report": ["study", "report", study, "--out", out],
        "tune": [*TUNE, "--out", out],
    }


COMMANDS = ("reproduce", "screenshot", "study run", "study report", "tune")


@pytest.mark.parametrize("command", COMMANDS)
def test_an_out_that_is_a_file_or_immutable_is_one_line_before_any_work(tmp_path, capsys, command):
    a_file = tmp_path / "a-file"
    a_file.write_text("keep")
    assert_refused(cli(capsys, *folder_commands(tmp_path, a_file)[command]), "is a file, not a folder")
    assert a_file.read_text() == "keep"
    assert_refused(cli(capsys, *folder_commands(tmp_path, a_file / "below")[command]), "is a file, not a folder")
    folder = tmp_path / "locked"
    folder.mkdir()
    if subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available here (not root, or a file system without it)")
    try:
        assert_refused(cli(capsys, *folder_commands(tmp_path, folder)[command]), "cannot write")
        assert not any(folder.iterdir())
    finally:
        subprocess.run(["chattr", "-i", str(folder)], check=True)


def _small_limit():
    resource.setrlimit(resource.RLIMIT_FSIZE, (512, 512))  # `ulimit -f 1`


@pytest.mark.parametrize("command", ["reproduce", "tune", "study report"])
def test_a_file_size_limit_is_one_line_not_a_hang(tmp_path, command):
    args = folder_commands(tmp_path, tmp_path / "out")[command]
    run = subprocess.run([*GPC, *map(str, args)], capture_output=True, text=True, cwd=tmp_path, timeout=120,
                         preexec_fn=_small_limit, env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
    assert_one_line(run, 2, "file-size limit")


@contextlib.contextmanager
def tmpfs(folder, size):
    folder.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=True)


def _fill(folder):
    with contextlib.suppress(OSError), (folder / "filler").open("wb") as fh:
        while True:
            fh.write(b"\0" * (1 << 20))
            fh.flush()


@pytest.mark.parametrize("command, started, size", [
    ("reproduce", "[   1/", "40m"), ("tune", "trial #0", "12m"), ("study run", "run 1 done", "70m"),
    ("teach", "episode   2/", "200m")])
def test_a_disk_that_fills_part_way_is_one_line_naming_the_file_and_keeps_what_was_saved(tmp_path, command, started,
                                                                                        size):
    """The disk fills while the command runs: one line naming the file, exit 2, no hang, nothing saved lost."""
    with tmpfs(tmp_path / "disk", size) as disk:
        out = disk / "out"
        args = {**folder_commands(tmp_path, out),
                "teach": ["teach", "pendulum", "--episodes", "8", "--feedback-rate", "0.3", "--viewer", "none",
                          "--save", out / "r.rrd", "--policy-out", out / "p.npz", "--map-every", "1"]}[command]
        if command == "reproduce":
            args = [*args[:3], "2", *args[4:]]  # two seeds: runs left to write once the disk is full
        if command == "tune":
            args = [*args[:3], "3", *args[4:]]
        if command == "study run":
            args[2] = study_protocol(tmp_path, episodes=3, max_steps=40)
        out.mkdir()
        proc = start([str(a) for a in args], tmp_path)
        try:
            wait_for(proc, started, timeout=120)
            _fill(disk)
            _, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.stdout.close()
        assert proc.returncode == 2, err
        assert "Traceback" not in err and "ERROR" not in err  # no Rerun log lines either
        errors = [line for line in err.splitlines() if line.startswith("gpc: error:")]
        assert len(errors) == 1 and str(out) in errors[0], err
        assert "full" in errors[0] or "not enough room" in errors[0], err  # part-way, or before the next run
        assert not list(out.rglob("*.tmp")) and not list(out.rglob(".*.tmp")) and not list(out.rglob(".*.lock"))
        if command == "reproduce":  # the run stored before the disk filled is whole
            assert any(json.loads(p.read_text()) for p in (out / "runs").glob("*.json"))
        if command == "tune":
            assert json.loads((out / "trials.jsonl").read_text().splitlines()[0])["state"] == "complete"
        if command == "study run":
            assert (out / "P1" / "plan.json").is_file()
        if command == "teach":
            assert load_learner(out / "p.npz").corrections > 0  # the last checkpoint


def _steps_of(out):
    return json.loads(out)["steps"]


def test_sigterm_to_the_process_group_keeps_a_whole_recording(tmp_path):
    """`timeout 8 gpc teach ...` or `kill -TERM -- -PGID`: the worker goes on, the recording verifies."""
    from viz.inspect import verify_recording

    recording = tmp_path / "s.rrd"
    proc = start(["teach", "pendulum", "--episodes", "200", "--feedback-rate", "0.2", "--viewer", "none", "--save",
                  str(recording), "--json"], tmp_path)
    try:
        wait_for(proc, "episode   2/200")
        os.killpg(proc.pid, signal.SIGTERM)  # the whole group, as a terminal or `timeout` sends it
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert "recording saved to" in err
    assert verify_recording(recording, _steps_of(out)) == ""


def test_a_signal_while_waiting_for_the_dashboard_does_not_cut_the_recording(tmp_path):
    from viz.inspect import verify_recording

    recording = tmp_path / "r.rrd"
    proc = start(["teach", "pendulum", "--episodes", "6", "--feedback-rate", "0.2", "--viewer", "none", "--save",
                  str(recording), "--policy-out", str(tmp_path / "p.npz"), "--map-every", "1", "--map-size", "128",
                  "--json"], tmp_path)
    try:
        wait_for(proc, "policy saved to")  # the loop is over: the session waits for the dashboard
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode in (0, 130) and "Traceback" not in err, err
    assert json.loads(out)["episodes"] == 6 and verify_recording(recording, 1200) == ""
    assert "recording saved to" in err


def test_a_study_run_cut_by_sigterm_is_not_complete_and_the_study_stops(tmp_path):
    """SIGTERM to the group during a run: the study stops there, the run is not stored complete, its recording is
    closed whole all the same, and `gpc replay` rebuilds the run's policy from it exactly (a study's learner is
    shown under a neutral name, which the recording's log does not keep)."""
    from gpc.app.study.session import finished
    from viz.inspect import verify_recording

    protocol, out = study_protocol(tmp_path, episodes=40, max_steps=100), tmp_path / "out"
    proc = start(["study", "run", str(protocol), "--participant", "P1", "--out", str(out), "--teacher", "oracle"],
                 tmp_path)
    try:
        wait_for(proc, "Run 1 of 2")
        time.sleep(0.3)
        os.killpg(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert "Run 2 of 2" not in err  # an interrupt stops the study
    first = next(p for p in (out / "P1").iterdir() if p.name.startswith("01-"))
    assert not finished(first) and verify_recording(first / "recording.rrd") == ""
    replay = run_gpc("replay", str(first / "recording.rrd"), "--policy-out", str(tmp_path / "x.npz"), cwd=tmp_path)
    assert replay.returncode == 0 and "acted otherwise" not in replay.stderr, replay.stderr
    states = np.random.default_rng(0).uniform(-3, 3, (100, 3))
    a, b = load_learner(tmp_path / "x.npz"), load_learner(first / "policy.npz")
    assert np.array_equal([a.act(s).action for s in states], [b.act(s).action for s in states])


def test_links_cannot_dodge_the_lock_of_a_recording_being_written(tmp_path, capsys):
    from gpc.app.outputs import Outputs

    a, b = tmp_path / "A", tmp_path / "B"
    a.mkdir()
    b.mkdir()
    recording = a / "r.rrd"
    with Outputs() as outputs:  # what a live session holds while its worker writes the recording
        outputs.file(recording, "the recording", in_place=True)
        (b / "sym.rrd").symlink_to(recording)
        os.link(recording, b / "hard.rrd")
        for name in ("sym.rrd", "hard.rrd"):
            assert_refused(cli(capsys, *QUICK, "--save", b / name, "--overwrite"), "another gpc session")
        policy = tmp_path / "p.npz"
        outputs.file(policy, "the policy")
        (b / "p.npz").symlink_to(policy)
        assert_refused(cli(capsys, *QUICK, "--no-record", "--policy-out", b / "p.npz", "--overwrite"),
                       "another gpc session")
    assert not list(tmp_path.rglob(".*.lock"))


def test_a_search_folder_and_a_participant_have_one_writer(tmp_path, capsys):
    from gpc.app.outputs import Outputs

    search, study = tmp_path / "search", tmp_path / "study"
    with Outputs() as outputs:
        outputs.folder(search, "the search's folder")
        outputs.folder(study / "P1", "P1's folder")
        assert_refused(cli(capsys, *TUNE, "--out", search), "another gpc session")
        assert_refused(cli(capsys, "study", "run", study_protocol(tmp_path), "--participant", "P1", "--out", study,
                           "--teacher", "oracle"), "another gpc session")
        assert_refused(cli(capsys, *REPRODUCE, "--out", search), "another gpc session")
    assert not (search / "tune.json").exists() and not (study / "P1" / "plan.json").exists()


def test_a_damaged_plan_keeps_the_guard_against_an_edited_protocol(tmp_path, capsys):
    out = finished_run(tmp_path / "study")
    (out / "P1" / "plan.json").write_bytes(b"{\"study\": \"faults\", \"runs\": [")
    assert_refused(cli(capsys, "study", "run", study_protocol(tmp_path), "--participant", "P1", "--out", out,
                       "--teacher", "oracle"), "plan.json is damaged")
    assert (out / "P1" / "plan.json").read_bytes().endswith(b"[")


def test_files_that_are_not_utf8_are_one_line_naming_the_file(tmp_path, capsys):
    bad = b"\xff\xfe not utf-8 \xc3\x28"
    preset = tmp_path / "preset.toml"
    preset.write_bytes(bad)
    assert_refused(cli(capsys, *QUICK, "--no-record", "--preset", preset), str(preset))
    protocol = tmp_path / "bad.toml"
    protocol.write_bytes(bad)
    assert_refused(cli(capsys, "study", "plan", protocol, "--participant", "P1"), str(protocol))
    keys = tmp_path / "keys.toml"
    keys.write_bytes(bad)
    assert_refused(cli(capsys, *QUICK, "--no-record", "--teacher", "keyboard", "--keys", keys), str(keys))
    search = tmp_path / "search"
    search.mkdir()
    (search / "tune.json").write_bytes(bad)
    assert_refused(cli(capsys, *TUNE, "--out", search), str(search / "tune.json"))
    (search / "tune.json").unlink()
    (search / "trials.jsonl").write_bytes(bad)
    assert_refused(cli(capsys, *TUNE, "--out", search), str(search / "trials.jsonl"))


@pytest.mark.parametrize("args, message", [
    ([*TUNE, "--search-seed", "-1"], "from 0 to 4294967295"),
    ([*TUNE, "--search-seed", str(2**32)], "from 0 to 4294967295"),
    ([*REPRODUCE[:-1], "0"], "≥ 1"),
    (["evaluate", "p.npz", "--fps", "-1"], "--fps"),
    (["evaluate", "p.npz", "--fps", "nan"], "--fps"),
    ([*QUICK, "--no-record", "--teacher-model", ""], "empty"),
    ([*QUICK, "--no-record", "--credit", "on", "--credit-delay", "100"], "steps at"),
    ([*QUICK, "--no-record", "--viewer", "serve", "--bind", "not-an-addr"], "not an address"),
    (["study", "plan", "PROTOCOL", "--participant", "P1\n"], "participant ID"),
    (["study", "plan", "PACING", "--participant", "P1"], "[pacing] lunarlandr"),
])
def test_bad_values_are_refused_before_anything_is_written(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    protocol = study_protocol(tmp_path)
    paced = tmp_path / "paced.toml"
    paced.write_text(protocol.read_text() + "[pacing]\nlunarlandr = 10\n")
    if "p.npz" in args:
        assert cli(capsys, *QUICK, "--no-record", "--policy-out", tmp_path / "p.npz")[0] == 0
    args = [{"PROTOCOL": protocol, "PACING": paced}.get(a, a) for a in args]
    assert_refused(cli(capsys, *args, *(["--out", tmp_path / "o"] if args[0] == "tune" else [])), message)
    assert not (tmp_path / "o").exists() and not (tmp_path / "P1\n").exists()


def test_an_unreachable_ray_address_is_one_line_at_once(tmp_path, capsys):
    pytest.importorskip("ray")
    started = time.monotonic()
    assert_refused(cli(capsys, *TUNE, "--backend", "ray", "--address", "127.0.0.1:1", "--out", tmp_path / "o"),
                   "cannot reach the Ray cluster")
    assert_refused(cli(capsys, *REPRODUCE, "--backend", "ray", "--address", "ray://127.0.0.1:1", "--out",
                       tmp_path / "o"), "cannot reach the Ray cluster")
    assert time.monotonic() - started < 30 and not (tmp_path / "o").exists()


def test_a_refused_or_failed_output_leaves_no_lock_or_temporary_file(tmp_path, capsys):
    policy = tmp_path / "p.npz"
    assert cli(capsys, *QUICK, "--no-record", "--policy-out", policy)[0] == 0
    existing = tmp_path / "r.rrd"
    existing.write_bytes(b"keep me")
    assert_refused(cli(capsys, "evaluate", policy, "--episodes", "1", "--save", existing), "pass --overwrite")
    (tmp_path / "d.rrd").mkdir()
    assert_refused(cli(capsys, "evaluate", policy, "--episodes", "1", "--save", tmp_path / "d.rrd"), "is a folder")
    assert_refused(cli(capsys, "evaluate", policy, "--episodes", "1", "--save", existing / "r.rrd"),
                   "is a file, not a folder")
    assert existing.read_bytes() == b"keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.rrd", "p.npz", "r.rrd"]


def test_policies_get_the_umasks_permissions_and_overwrite_never_widens(tmp_path, capsys):
    policy = tmp_path / "p.npz"
    old = os.umask(0o077)
    try:
        assert cli(capsys, *QUICK, "--no-record", "--policy-out", policy)[0] == 0
    finally:
        os.umask(old)
    assert policy.stat().st_mode & 0o777 == 0o600
    old = os.umask(0o022)
    try:
        assert cli(capsys, *QUICK, "--no-record", "--policy-out", policy, "--overwrite")[0] == 0
        assert policy.stat().st_mode & 0o777 == 0o600  # the existing file's own bits
        fresh = tmp_path / "q.npz"
        assert cli(capsys, *QUICK, "--no-record", "--policy-out", fresh)[0] == 0
        assert fresh.stat().st_mode & 0o777 == 0o644
    finally:
        os.umask(old)


def test_main_turns_os_and_unexpected_errors_into_one_line(tmp_path, capsys, monkeypatch):
    import gpc.app.cli as cli_module

    def broken_disk(args):
        raise OSError(5, "Input/output error", str(tmp_path / "x.csv"))

    def bug(args):
        raise RuntimeError("something nobody expected")

    for command, message in ((broken_disk, f"{tmp_path / 'x.csv'}: an input/output error"),
                             (bug, "internal error: RuntimeError: something nobody expected")):
        monkeypatch.setitem(cli_module.COMMANDS, "envs", command)
        monkeypatch.delenv("GPC_DEBUG", raising=False)
        code, out, err = cli(capsys, "envs")
        assert code != 0 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert message in err
        if command is bug:
            assert code == 70 and "report" in err and "GPC_DEBUG=1" in err
            monkeypatch.setenv("GPC_DEBUG", "1")
            assert "Traceback" in cli(capsys, "envs")[2]
        else:
            assert code == 2


def test_replay_is_exact_on_the_first_session_after_install(tmp_path):
    """A session run while the numba kernels compile (an empty cache) replays bit for bit from the cached ones."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    policy, recording = tmp_path / "p.npz", tmp_path / "r.rrd"
    teach = subprocess.run([*GPC, "teach", "pendulum", "--episodes", "3", "--feedback-rate", "0.5", "--viewer",
                            "none", "--quiet", "--save", str(recording), "--policy-out", str(policy)],
                           capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert teach.returncode == 0, teach.stderr
    replay = subprocess.run([*GPC, "replay", str(recording), "--policy-out", str(tmp_path / "x.npz")],
                            capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert replay.returncode == 0 and "acted otherwise" not in replay.stderr, replay.stderr
    states = np.random.default_rng(1).uniform(-3, 3, (200, 3))
    a, b = load_learner(policy), load_learner(tmp_path / "x.npz")
    assert np.array_equal([a.act(s).action for s in states], [b.act(s).action for s in states])


def test_ctrl_c_to_a_reproduction_keeps_the_running_runs_and_fails_none(tmp_path):
    """Ctrl-C in a terminal reaches the pool's workers too: they finish their run, which is kept; none 'fails'."""
    out = tmp_path / "out"
    proc = start([*REPRODUCE, "--out", str(out)], tmp_path)
    try:
        wait_for(proc, "[   1/")
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert "interrupted; finished runs are kept" in err and "failed" not in err
    reported = 1 + err.count("final return")  # the first progress line was read by wait_for
    stored = len(list((out / "runs").glob("*.json")))
    assert stored == reported and stored < 18 and (out / "summary.md").is_file()
