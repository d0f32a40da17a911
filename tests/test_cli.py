import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gpc.registry import load_learner
from viz.inspect import summarize


def gpc_cli(*args, timeout=120, cwd=None, **kwargs):
    # A scratch working directory, so that default recordings never land in the repository.
    cwd = cwd or os.environ.get("GPC_TEST_CWD") or "/tmp"
    return subprocess.run([sys.executable, "-m", "gpc", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, **kwargs)


def test_teach_then_evaluate_end_to_end(tmp_path):
    policy = tmp_path / "pendulum.npz"
    run = gpc_cli("teach", "pendulum", "--episodes", "2", "--feedback-rate", "0.2", "--seed", "1",
                  "--policy-out", str(policy), "--no-record")
    assert run.returncode == 0, run.stderr
    assert "episode   2/2" in run.stderr and "| episodes |" in run.stdout
    learner = load_learner(policy)
    assert learner.dictionary_size() > 10 and learner.env_id == "pendulum"
    ev = gpc_cli("evaluate", str(policy), "--episodes", "2", "--json")
    assert ev.returncode == 0, ev.stderr
    result = json.loads(ev.stdout)
    assert len(result["returns"]) == 2
    assert result["mean"] == pytest.approx(np.mean(result["returns"]))
    again = gpc_cli("teach", "pendulum", "--episodes", "1", "--policy-in", str(policy), "--policy-out",
                    str(policy), "--quiet", "--no-record")
    assert again.returncode == 0, again.stderr
    assert load_learner(policy).corrections > learner.corrections


@pytest.mark.parametrize(
    "args, message",
    [
        (["teach", "no-such-env"], "unknown environment 'no-such-env': use one of pendulum"),
        (["teach", "pendulum", "--feedback-rate", "1.5"], "expected a number in [0, 1]"),
        (["teach", "pendulum", "--error-rate", "-0.1"], "expected a number in [0, 1]"),
        (["teach", "pendulum", "--episodes", "-3"], "expected a whole number ≥ 0"),
        (["teach", "CartPole-v1"], "Discrete action space"),
        (["teach", "MountainCarContinuous-v0"], "needs a reference controller"),
        (["teach", "pendulum", "--set", "no_such_setting=1"], "unknown GPC setting"),
        (["teach", "pendulum", "--feedback-schedule", "sometimes"], "bad feedback schedule"),
        (["evaluate", "missing.npz"], "no such policy file"),
    ],
)
def test_bad_input_is_one_clear_line_and_exit_code_2(args, message, tmp_path):
    run = gpc_cli(*args, cwd=tmp_path)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gpc: error:") and message in lines[0], run.stderr


def test_a_policy_for_another_env_is_refused(tmp_path):
    policy = tmp_path / "p.npz"
    taught = gpc_cli("teach", "pendulum", "--episodes", "1", "--quiet", "--no-record", "--policy-out", str(policy))
    assert taught.returncode == 0
    run = gpc_cli("teach", "cartpole", "--policy-in", str(policy))
    assert run.returncode == 2 and "taught on 'pendulum', not 'cartpole'" in run.stderr
    run = gpc_cli("evaluate", str(policy), "--env", "cartpole")
    assert run.returncode == 2 and "expects 3 states" in run.stderr
    run = gpc_cli("teach", "pendulum", "--save", str(policy / "x.rrd"), "--viewer", "none")  # a file in the way
    assert run.returncode == 2 and f"{policy} is a file, not a folder" in run.stderr
    (tmp_path / "best.toml").write_text("base = 'tuned'\n")  # another kind of file: no talk of pickles
    run = gpc_cli("teach", "pendulum", "--policy-in", str(tmp_path / "best.toml"), "--no-record")
    assert run.returncode == 2 and "not a policy file" in run.stderr and "pickle" not in run.stderr


def test_envs_lists_the_benchmarks():
    run = gpc_cli("envs", "--json")
    rows = json.loads(run.stdout)
    assert [r["name"] for r in rows] == ["pendulum", "cartpole", "lunarlander"]
    assert all(r["reference"] for r in rows)


RERUN = str(Path(sys.executable).with_name("rerun"))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_saves_policy_and_a_valid_recording_and_exits_130(tmp_path, sig):
    policy, recording = tmp_path / "interrupted.npz", tmp_path / "interrupted.rrd"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gpc", "teach", "lunarlander", "--episodes", "500", "--feedback-rate", "0.3",
         "--policy-out", str(policy), "--save", str(recording), "--viewer", "none"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    deadline = time.monotonic() + 90
    lines = []
    while time.monotonic() < deadline:  # wait until teaching is under way
        line = proc.stderr.readline()
        lines.append(line)
        if "episode   1/500" in line:
            break
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, "".join(lines) + err
    assert "(interrupted)" in out
    assert load_learner(policy).dictionary_size() > 0
    verify = subprocess.run([RERUN, "rrd", "verify", str(recording)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    summary = summarize(recording)
    assert summary["episodes"] >= 2 and summary["corrections"] > 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["teach", "pendulum", "--seed", "-1"], "expected a whole number ≥ 0"),
        (["teach", "pendulum", "--set", "policy_variance=abc"],
         "--set policy_variance must be a number > 0, got 'abc'"),
        (["evaluate", "p.npz", "--episodes", "0"], "--episodes must be at least 1"),
        (["screenshot", "x.rrd", "--size", "big"], "expected WIDTHxHEIGHT in pixels"),
        (["teach", "pendulum", "--save", "x.rrd", "--no-record"], "contradict each other"),
        (["teach", "pendulum", "--max-steps", "0", "--no-record"], "must be at least 1, got 0"),
        (["teach", "pendulum", "--map-size", "1", "--no-record"], "--map-size must be from 4 to 512 grid points"),
        (["teach", "pendulum", "--feedback-schedule", "exp:abc", "--no-record"], "exp: takes a number"),
    ],
)
def test_more_bad_input(args, message, tmp_path):
    run = gpc_cli(*args, cwd=tmp_path)
    assert run.returncode == 2 and message in run.stderr, run.stderr


def test_policy_in_refuses_settings_it_would_ignore(tmp_path):
    policy = tmp_path / "c.npz"
    assert gpc_cli("teach", "pendulum", "--learner", "coach", "--episodes", "1", "--quiet", "--no-record",
                   "--policy-out", str(policy)).returncode == 0
    run = gpc_cli("teach", "pendulum", "--policy-in", str(policy), "--no-alr", "--set", "constant_rate=5")
    assert run.returncode == 2 and "drop --set, --no-alr" in run.stderr
    run = gpc_cli("teach", "pendulum", "--policy-in", str(policy), "--active-learning", "--no-record")
    assert run.returncode == 2 and "COACH does not have" in run.stderr


def test_the_command_runs_blas_on_one_thread_and_respects_a_choice():
    # numpy and scipy each load an OpenBLAS; the command must have set both to one thread before loading
    # them, which works only if `import gpc` itself imports nothing heavy.
    probe = (
        "import sys, gpc; assert 'numpy' not in sys.modules\n"
        "import gpc.app.cli, scipy.linalg\n"
        "from threadpoolctl import threadpool_info\n"
        "print(sorted({i['num_threads'] for i in threadpool_info() if i['internal_api'] == 'openblas'}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[1]"
    env["OPENBLAS_NUM_THREADS"] = "2"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=60)
    assert out.stdout.strip() == "[2]", out.stderr


def test_teach_takes_a_preset_file_and_set_goes_on_top(tmp_path):
    from gpc.presets import load_preset_file

    preset = tmp_path / "best.toml"
    preset.write_text('base = "paper"\n\n[pendulum.gpc]\nconstant_rate = 0.07\nthreshold = 0.2\n')
    assert load_preset_file(preset).overrides("pendulum", "gpc") == {"constant_rate": 0.07, "threshold": 0.2}
    policy = tmp_path / "p.npz"
    run = gpc_cli("teach", "pendulum", "--episodes", "1", "--quiet", "--no-record", "--preset", str(preset),
                  "--set", "threshold=0.3", "--policy-out", str(policy), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    config = load_learner(policy).config
    assert config.constant_rate == 0.07 and config.threshold == 0.3  # the file, then --set
    assert config.human_variance == 0.7  # the base variant is Table II's, not the tuned preset's 1.5
    bad = gpc_cli("teach", "pendulum", "--preset", str(tmp_path / "missing.toml"), cwd=tmp_path)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "the built-in presets are tuned and paper" in bad.stderr
    other = gpc_cli("teach", "cartpole", "--preset", str(preset), "--no-record", cwd=tmp_path)  # not silently ignored
    assert other.returncode == 2 and "has settings for pendulum gpc, not for cartpole gpc" in other.stderr


def test_help_settings_lists_every_setting_with_its_meaning_and_preset_values(tmp_path):
    from gpc.agent import GPCConfig

    run = gpc_cli("teach", "pendulum", "--help-settings", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    text = run.stdout + run.stderr
    import dataclasses

    for f in dataclasses.fields(GPCConfig):
        assert f.name in text, f.name
    assert "fixed_rate" in text and "constant_rate" in text and "1.5" in text  # the pendulum preset's c_h
    assert "| [4, 4, 0.1, 0.5] |" in text  # a list as --set takes it


def test_set_takes_a_list_as_it_is_shown_and_as_people_write_it():
    from gpc.agent import GPCConfig
    from gpc.settings import SettingError, parse_setting

    for text in ("[1, 2.5, 3]", "(1, 2.5, 3)", "1,2.5,3"):
        assert parse_setting(GPCConfig, "policy_weights", text) == (1.0, 2.5, 3.0)
    assert parse_setting(GPCConfig, "policy_weights", "null") is None
    with pytest.raises(SettingError, match=r"a list of numbers > 0, e.g. \[1, 2, 3\] \(or null\), got 'abc'"):
        parse_setting(GPCConfig, "policy_weights", "abc")


def test_a_paced_session_says_how_punctual_its_actions_were(tmp_path):
    run = gpc_cli("teach", "pendulum", "--episodes", "1", "--fps", "200", "--max-steps", "40", "--no-record",
                  "--quiet", "--json", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    late = result["action_lateness_ms"]
    assert set(late) == {"p50", "p99", "max"} and 0 <= late["p50"] <= late["p99"] <= late["max"] < 1000
    assert result["step_interval_ms"]["p50"] == pytest.approx(5.0, abs=4.0)


def test_evaluate_can_record_a_saved_policy_flying(tmp_path):
    policy = tmp_path / "p.npz"
    assert gpc_cli("teach", "pendulum", "--episodes", "1", "--quiet", "--no-record", "--policy-out", str(policy),
                   cwd=tmp_path).returncode == 0
    recording = tmp_path / "watch.rrd"
    run = gpc_cli("evaluate", str(policy), "--episodes", "2", "--save", str(recording), "--viewer", "none",
                  "--json", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    plain = gpc_cli("evaluate", str(policy), "--episodes", "2", "--json", cwd=tmp_path)
    assert json.loads(run.stdout)["returns"] == json.loads(plain.stdout)["returns"]  # watching changes nothing
    verify = subprocess.run([RERUN, "rrd", "verify", str(recording)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    from viz.inspect import summarize

    summary = summarize(recording)
    assert summary["episodes"] == 2 and summary["corrections"] == 0
    assert summary["entities"]["/env/scene/rod"]["rows"] > 1


def test_sessions_started_in_the_same_second_claim_different_recordings(tmp_path, monkeypatch):
    """The default name is claimed by creating the file; a session that fails before recording leaves none."""
    from types import SimpleNamespace

    from gpc.app.teach import _recording_path

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("time.strftime", lambda fmt: "20260101-000000")
    first, second = (_recording_path(None, SimpleNamespace(name="pendulum"), SimpleNamespace(name="gpc"), "oracle")
                     for _ in range(2))
    assert first[1] and second[1] and first[0] != second[0]
    assert first[0].exists() and second[0].name == "pendulum-gpc-oracle-20260101-000000-2.rrd"
    (tmp_path / "other").mkdir()
    failed = gpc_cli("teach", "pendulum", "--policy-out", "p.txt", "--viewer", "none", cwd=tmp_path / "other")
    assert failed.returncode == 2 and "--policy-out expects a path ending in .npz" in failed.stderr
    assert not list((tmp_path / "other" / "recordings").iterdir())


def test_a_display_that_cannot_be_opened_is_one_line_with_what_to_do(tmp_path):
    """A stale DISPLAY (an SSH session's, a closed X server): the viewer dies at once; say what else works."""
    stale = {**os.environ, "DISPLAY": ":77", "WAYLAND_DISPLAY": ""}
    run = gpc_cli("teach", "pendulum", "--episodes", "1", "--no-record", "--viewer", "spawn", cwd=tmp_path, env=stale)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1, run.stderr
    assert "the Rerun viewer exited at once" in lines[0] and "use --viewer serve" in lines[0]
    assert "\x1b[" not in lines[0] and ".rs:" not in lines[0]  # neither colours nor the Rust source's path
    # Without --viewer (the default spawns one where a display is set) the session goes on without a window.
    run = gpc_cli("teach", "pendulum", "--episodes", "1", "--save", "s.rrd", cwd=tmp_path, env=stale)
    assert run.returncode == 0, run.stderr
    assert "gpc: note: no viewer window (the Rerun viewer exited at once" in run.stderr
    assert summarize(tmp_path / "s.rrd")["episodes"] == 1


def test_a_reader_that_goes_away_does_not_cut_the_session_short(tmp_path):
    """`gpc teach ... 2>&1 | head -3`: the session goes on to the end and closes its recording."""
    recording, policy = tmp_path / "r.rrd", tmp_path / "p.npz"
    proc = subprocess.Popen([sys.executable, "-m", "gpc", "teach", "pendulum", "--episodes", "8", "--save",
                             str(recording), "--viewer", "none", "--policy-out", str(policy)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=tmp_path)
    proc.stdout.readline()
    proc.stdout.close()  # as head does after its lines
    assert proc.wait(timeout=120) == 0
    summary = summarize(recording)
    assert summary["episodes"] == 8 and load_learner(policy).corrections == summary["corrections"]
    verify = subprocess.run([RERUN, "rrd", "verify", str(recording)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr


def test_every_command_prints_its_help():
    """argparse formats help with %: a stray one in an option's help breaks --help of its command alone."""
    import argparse

    from gpc.app.cli import build_parser

    parser = build_parser()
    [sub] = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert len(sub.choices) >= 10
    for name, command in sub.choices.items():
        assert command.format_help(), name
        for action in command._actions:
            if isinstance(action, argparse._SubParsersAction):
                for inner in action.choices.values():
                    assert inner.format_help(), name
