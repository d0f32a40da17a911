"""The terminal teacher: key decoding, and the teacher and `gpc teach --teacher terminal` driven through a pty."""

import fcntl
import os
import subprocess
import sys
import termios
import time

import numpy as np
from helpers import wait_for

from gpc.protocols import Action
from gpc.registry import load_learner
from teachers.keyboard import EpisodeStart, default_keymap
from teachers.terminal import QueryCue, TerminalTeacher, decode_keys


def action(k=1, q=np.nan):
    return Action(np.zeros(k), np.full(k, np.nan), np.full(k, np.nan), np.full(k, q))


def test_decoding_arrows_control_keys_and_split_sequences():
    assert decode_keys("\x1b[A\x1b[B\x1b[C\x1b[D\x1bOD") == (["up", "down", "right", "left", "left"], "")
    assert decode_keys(" \x7f\x08aZ\x03") == (["space", "backspace", "backspace", "a", "z", "ctrl-c"], "")
    assert decode_keys("\x1b") == (["esc"], "")
    assert decode_keys("x\x1b[", final=False) == (["x"], "\x1b[")  # the rest of the arrow is still to come
    names, tail = decode_keys("\x1b[", final=False)
    assert decode_keys(tail + "C") == (["right"], "")
    assert decode_keys("\x1b[99~a") == (["a"], "")  # unknown sequences are dropped, not misread


def test_keys_no_terminal_can_report_are_refused():
    from teachers.keyboard import parse_keymap

    try:
        TerminalTeacher(parse_keymap({"shift": [0, 1], "a": [0, -1]}, 1), listen=False)
    except ValueError as exc:
        assert "shift" in str(exc)
    else:
        raise AssertionError("a Shift binding was accepted")


def test_every_press_is_one_correction_and_control_keys_steer():
    teacher = TerminalTeacher(default_keymap("lunarlander", 2), listen=False)
    teacher.press("up")
    teacher.press("up")  # auto-repeat of a held key: still one correction per step
    np.testing.assert_array_equal(teacher.advise(None, action(2)).h, [1, 0])
    np.testing.assert_array_equal(teacher.advise(None, action(2)).h, [0, 0])  # no release: nothing more
    teacher.press("left")
    teacher.press("right")
    np.testing.assert_array_equal(teacher.advise(None, action(2)).h, [0, 0])  # opposites cancel
    teacher.press("space")
    teacher.press("left")  # during a pause: corrects nothing
    teacher.press("space")
    np.testing.assert_array_equal(teacher.advise(None, action(2)).h, [0, 0])
    teacher.press("backspace")
    teacher.press("esc")
    assert teacher.control.end_episode and teacher.control.end_session


def test_the_teacher_reads_a_pty_in_cbreak_mode_and_restores_it():
    master, slave = os.openpty()
    before = termios.tcgetattr(slave)
    teacher = TerminalTeacher(default_keymap("cartpole", 1), tty=slave)
    try:
        during = termios.tcgetattr(slave)
        assert not during[3] & termios.ICANON and not during[3] & termios.ECHO
        assert during[3] & termios.ISIG  # Ctrl-C still interrupts
        os.write(master, b"\x1b[C")
        assert wait_for(lambda: teacher.presses == 1)
        np.testing.assert_array_equal(teacher.advise(None, action()).h, [1])
        os.write(master, b"\x1b")  # a lone ESC is the Escape key once nothing follows
        assert wait_for(lambda: teacher.control.end_session)
        with teacher.suspend():
            assert termios.tcgetattr(slave) == before  # line mode for questions
        assert not termios.tcgetattr(slave)[3] & termios.ICANON
    finally:
        teacher.close()
    assert termios.tcgetattr(slave) == before
    os.close(master)
    os.close(slave)


def test_episodes_start_paused_and_the_cue_shows_when_feedback_is_wanted(capsys):
    import io

    stream = io.StringIO()
    teacher = TerminalTeacher(default_keymap("pendulum", 1), listen=False,
                              start=EpisodeStart("paused", stream=stream))
    teacher.start.new_run("run 1 of 2 · ", 3)
    teacher.reset(0)
    assert teacher.control.paused and "run 1 of 2 · episode 1 of 3: press Space when ready" in stream.getvalue()
    cue = QueryCue(0.5, stream=stream, min_seconds=0.0)
    assert cue.wanted(action(q=0.8)) and not cue.wanted(action(q=0.2)) and not cue.wanted(action())


def _spawn_on_pty(argv, cwd):
    """A child whose controlling terminal is a new pty (as a person's terminal, or ssh -t, would be)."""
    master, slave = os.openpty()

    def own_terminal():
        os.setsid()
        fcntl.ioctl(0, termios.TIOCSCTTY, 0)

    proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, cwd=cwd, preexec_fn=own_terminal,
                            env={k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")})
    os.close(slave)
    return proc, master


def _read_until(master, text, timeout=60.0):
    out = b""
    deadline = time.monotonic() + timeout
    while text.encode() not in out:
        assert time.monotonic() < deadline, out.decode(errors="replace")
        try:
            out += os.read(master, 4096)
        except OSError:
            break
    return out.decode(errors="replace")


def test_without_a_display_a_person_teaches_from_the_terminal(tmp_path):
    policy = tmp_path / "p.npz"
    proc, master = _spawn_on_pty(
        [sys.executable, "-m", "gpc", "teach", "pendulum", "--teacher", "keyboard", "--episodes", "2", "--fps", "40",
         "--no-record", "--viewer", "none", "--policy-out", str(policy), "--start", "now"], tmp_path)
    try:
        seen = _read_until(master, "teaching pendulum")
        assert "reading your keys from this terminal instead" in seen
        for _ in range(5):
            os.write(master, b"\x1b[D")
            time.sleep(0.1)
        os.write(master, b"\x1b")
        seen += _read_until(master, "episodes")
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    assert proc.returncode == 0, seen
    # five presses, 0.1 s apart at 40 steps/s: one correction each, unless a busy machine put two in one step
    assert 3 <= load_learner(policy).corrections <= 5
