import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_for

import gpc
from gpc.protocols import Action, Feedback, SessionControl
from gpc.registry import load_learner
from teachers import REFERENCES, OracleTeacher
from teachers.keyboard import (
    KeyboardTeacher,
    MixedTeacher,
    default_keymap,
    describe_keymap,
    feedback_from_keys,
    load_keymap,
    parse_keymap,
)
from viz.inspect import summarize

NAN = np.full(2, np.nan)


def action(k=1):
    return Action(np.zeros(k), np.full(k, np.nan), np.full(k, np.nan), np.full(k, np.nan))


# ------------------------------------------------------------------------------------ pure logic
def test_default_maps_mean_what_the_picture_suggests():
    pendulum = default_keymap("pendulum", 1)
    assert pendulum.bindings == {"left": (0, 1), "right": (0, -1)}  # +torque moves the top to the left
    assert default_keymap("cartpole", 1).bindings == {"left": (0, -1), "right": (0, 1)}
    lunar = default_keymap("lunarlander", 2).bindings
    assert lunar["up"] == (0, 1) and lunar["down"] == (0, -1) and lunar["right"] == (1, 1) and lunar["left"] == (1, -1)
    other = default_keymap("Some-v0", 3).bindings
    assert other["right"] == (0, 1) and other["up"] == (1, 1) and other["a"] == (2, -1)
    text = describe_keymap(lunar_map := default_keymap("lunarlander", 2))
    assert "more main engine" in text and "esc" in text and lunar_map.action_dim == 2


def test_lateral_engine_direction_matches_the_map():
    env = gpc.make_env("lunarlander")
    velocities = []
    for lateral in (1.0, -1.0):
        state, _ = env.reset(seed=0)
        for _ in range(20):
            state, *_ = env.step(np.array([-1.0, lateral], dtype=np.float32))
        velocities.append(state[2])
    assert velocities[0] > velocities[1]  # "right" (+1) pushes the lander towards +x


@pytest.mark.parametrize(
    "mapping, message",
    [
        ({}, "non-empty"),
        ({"left": [1, 1]}, "dimension 1 does not exist"),
        ({"left": [0, 2]}, "sign must be"),
        ({"left": "more"}, "expected [dimension, sign]"),
        ({"nosuchkey": [0, 1]}, "unknown key"),
        ({"space": [0, 1]}, "reserved"),
    ],
)
def test_bad_key_maps_are_explained(mapping, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[")):
        parse_keymap(mapping, 1)


def test_key_map_files(tmp_path):
    toml = tmp_path / "keys.toml"
    toml.write_text('j = [0, -1]\nl = [0, 1]\n')
    assert load_keymap(toml, 1).bindings == {"j": (0, -1), "l": (0, 1)}
    js = tmp_path / "keys.json"
    js.write_text('{"up": [0, 1], "down": [0, 5]}')
    with pytest.raises(ValueError, match="keys.json: key 'down'"):
        load_keymap(js, 1)
    broken = tmp_path / "broken.toml"
    broken.write_text("j = [0,")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_keymap(broken, 1)


def test_opposite_keys_cancel():
    keymap = default_keymap("lunarlander", 2)
    np.testing.assert_array_equal(feedback_from_keys(keymap, {"up", "left"}), [1, -1])
    np.testing.assert_array_equal(feedback_from_keys(keymap, {"left", "right", "up"}), [1, 0])


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_held_keys_correct_at_a_steady_rate_and_repeats_are_ignored():
    clock = FakeClock()
    teacher = KeyboardTeacher(default_keymap("cartpole", 1), correction_hz=10, clock=clock, listen=False)
    teacher.press("right")
    given = []
    for step in range(30):  # 30 steps at 100 Hz = 0.3 s of holding
        clock.now = step * 0.01
        if step % 3 == 0:
            teacher.press("right")  # the keyboard's auto-repeat
        given.append(int(teacher.advise(None, action()).h[0]))
    assert given.count(1) == 3 and given[0] == 1 and set(given) <= {0, 1}
    assert teacher.presses == 1
    teacher.release("right")
    assert teacher.advise(None, action()).h[0] == 0
    # a tap shorter than a step still counts, once
    teacher.press("left")
    teacher.release("left")
    clock.now += 1
    assert teacher.advise(None, action()).h[0] == -1 and teacher.advise(None, action()).h[0] == 0


def test_control_keys():
    teacher = KeyboardTeacher(default_keymap("pendulum", 1), listen=False)
    teacher.press("space")
    assert teacher.control.paused
    teacher.release("space")
    teacher.press("space")
    assert not teacher.control.paused
    teacher.press("backspace")
    assert teacher.control.end_episode  # the loop clears it when the next episode starts
    teacher.press("esc")
    assert teacher.control.end_session


def test_mixed_teacher_lets_the_person_override_and_says_who():
    oracle = OracleTeacher(lambda s: np.array([1.0, 1.0]), [-1, -1], [1, 1], feedback_rate=1.0, seed=0)
    person = KeyboardTeacher(default_keymap("lunarlander", 2), listen=False)
    mixed = MixedTeacher(oracle, person)
    mixed.reset(0)
    a = Action(np.zeros(2), NAN, NAN, NAN)
    feedback = mixed.advise(None, a)
    np.testing.assert_array_equal(feedback.h, [1, 1])
    assert feedback.sources == ("oracle", "oracle")
    person.press("left")
    feedback = mixed.advise(None, a)
    np.testing.assert_array_equal(feedback.h, [1, -1])
    assert feedback.sources == ("oracle", "person")


def test_loop_honours_pause_episode_end_and_session_end():
    class Scripted:
        def __init__(self):
            self.control = SessionControl()
            self.calls = 0

        def reset(self, seed=None):
            pass

        def advise(self, state, act):
            self.calls += 1
            if self.calls == 5:
                self.control.end_episode = True
            if self.calls == 12:
                self.control.end_session = True
            return Feedback(np.zeros(1, dtype=int))

        def close(self):
            pass

    env = gpc.make_env("pendulum")
    history = gpc.teach(env, gpc.make_learner("gpc", env), Scripted(), 5, seed=0)
    assert [e.steps for e in history.episodes] == [5, 7] and history.interrupted


def test_real_time_pacing_keeps_the_frame_rate():
    env = gpc.make_env("pendulum")
    teacher = OracleTeacher(REFERENCES["pendulum"], [-2], [2], seed=0)
    started = time.perf_counter()
    history = gpc.teach(env, gpc.make_learner("gpc", env), teacher, 1, seed=0, fps=100, max_steps=50)
    assert 0.45 <= time.perf_counter() - started < 2.0 and history.episodes[0].steps == 50


# ------------------------------------------------------------------------------------ under Xvfb
def _tools_or_skip():
    missing = [tool for tool in ("Xvfb", "xdotool") if shutil.which(tool) is None]
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the keyboard tests, but {missing} are missing (.ci/run installs them)")
        pytest.skip(f"{missing} not installed")


@pytest.fixture(scope="module")
def xvfb():
    _tools_or_skip()
    display = None
    for number in range(90, 120):
        if not Path(f"/tmp/.X11-unix/X{number}").exists() and not Path(f"/tmp/.X{number}-lock").exists():
            display = number
            break
    assert display is not None, "no free X display number"
    proc = subprocess.Popen(["Xvfb", f":{display}", "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 10
    while not Path(f"/tmp/.X11-unix/X{display}").exists():
        assert time.monotonic() < deadline and proc.poll() is None, "Xvfb did not start"
        time.sleep(0.05)
    yield f":{display}"
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=10)


def xdotool(display, *args):
    subprocess.run(["xdotool", *args], env={**os.environ, "DISPLAY": display}, check=True, timeout=10)


def test_listener_hears_presses_holds_and_releases(xvfb, monkeypatch):
    monkeypatch.setenv("DISPLAY", xvfb)
    teacher = KeyboardTeacher(default_keymap("lunarlander", 2), correction_hz=1000)
    try:
        for key, name, h in (("Left", "left", [0, -1]), ("Right", "right", [0, 1]), ("Up", "up", [1, 0]),
                             ("Down", "down", [-1, 0])):
            xdotool(xvfb, "keydown", key)
            assert wait_for(lambda n=name: n in teacher._held), f"{key} press not heard"
            np.testing.assert_array_equal(teacher.advise(None, action(2)).h, h)
            time.sleep(0.01)
            np.testing.assert_array_equal(teacher.advise(None, action(2)).h, h)  # still held
            xdotool(xvfb, "keyup", key)
            assert wait_for(lambda n=name: n not in teacher._held), f"{key} release not heard"
            np.testing.assert_array_equal(teacher.advise(None, action(2)).h, [0, 0])
        xdotool(xvfb, "key", "Escape")
        assert wait_for(lambda: teacher.control.end_session)
    finally:
        teacher.close()


def test_a_person_teaches_pendulum_from_the_command_line(xvfb, tmp_path):
    recording, policy = tmp_path / "keys.rrd", tmp_path / "keys.npz"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gpc", "teach", "pendulum", "--teacher", "keyboard", "--episodes", "3",
         "--fps", "30", "--viewer", "none", "--save", str(recording), "--policy-out", str(policy), "--start", "now"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
        env={**os.environ, "DISPLAY": xvfb, "PYTHONUNBUFFERED": "1"},
    )
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            lines.append(line)
            if line.startswith("teaching pendulum"):
                break
        assert "  push the top to the left (counter-clockwise torque)" in "".join(lines)
        time.sleep(1.0)
        xdotool(xvfb, "keydown", "Left")
        time.sleep(0.8)
        xdotool(xvfb, "keyup", "Left")
        xdotool(xvfb, "key", "Right")
        time.sleep(0.3)
        xdotool(xvfb, "key", "Escape")
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, "".join(lines) + err
    summary = summarize(recording)
    assert summary["corrections"] >= 3 and summary["feedback_events"] >= 3
    learner = load_learner(policy)
    assert learner.dictionary_size() >= 1 and learner.corrections == summary["feedback_events"]


def test_without_a_display_the_keyboard_teacher_explains_itself(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    run = subprocess.run([sys.executable, "-m", "gpc", "teach", "pendulum", "--teacher", "keyboard", "--no-record"],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert lines[-1].startswith("gpc: error: the keyboard teacher listens to the keys through the X display")
    assert "--teacher terminal" in lines[-1] and "--teacher oracle" in lines[-1] and "Traceback" not in run.stderr
    assert "('" not in lines[-1]  # no raw exception tuple
