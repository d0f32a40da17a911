"""The gamepad teacher, driven by SDL's virtual joysticks under the dummy video driver: no hardware, no display."""

import io
import json
import os
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_for
from virtual_pad import HEADLESS, VirtualPad, load_sdl

import gpc
from gpc.protocols import Action
from teachers import OracleTeacher
from teachers.gamepad import (
    CONTROLLER_CONTROLS,
    SDL_LOCK,
    GamepadTeacher,
    GamepadUnavailable,
    PadMap,
    control_label,
    default_padmap,
    describe_padmap,
    load_padmap,
    parse_padmap,
)
from teachers.keyboard import EpisodeStart, MixedTeacher, default_keymap


def action(k=1):
    return Action(np.zeros(k), np.full(k, np.nan), np.full(k, np.nan), np.full(k, np.nan))


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


# ------------------------------------------------------------------------------------ pure logic
def test_default_maps_mirror_the_keyboard():
    pendulum = default_padmap("pendulum", 1)
    assert pendulum.bindings == {"dpad_left": (0, 1), "left_stick_left": (0, 1), "dpad_right": (0, -1),
                                 "left_stick_right": (0, -1)}
    assert pendulum.meanings["dpad_left"] == default_keymap("pendulum", 1).meanings["left"]
    cartpole = default_padmap("cartpole", 1).bindings
    assert cartpole["dpad_left"] == cartpole["left_stick_left"] == (0, -1) and cartpole["dpad_right"] == (0, 1)
    lunar = default_padmap("lunarlander", 2)
    assert lunar.bindings["dpad_up"] == lunar.bindings["left_stick_up"] == (0, 1)
    assert lunar.bindings["left_stick_down"] == (0, -1) and lunar.bindings["left_stick_right"] == (1, 1)
    assert lunar.session == {"pause": "start", "end_episode": "back", "end_session": "guide"}
    assert lunar.reads == "controller" and lunar.joystick.reads == "joystick"
    assert lunar.joystick.bindings["hat0_up"] == lunar.joystick.bindings["axis1_minus"] == (0, 1)
    assert lunar.joystick.session == {"pause": "button0", "end_episode": "button1", "end_session": "button2"}
    other = default_padmap("Some-v0", 4).bindings
    assert other["dpad_right"] == (0, 1) and other["left_stick_up"] == (1, 1) and other["right_stick_left"] == (2, -1)
    assert other["right_stick_up"] == (3, 1)
    assert default_padmap("Some-v0", 6).bindings["left_trigger"] == (5, -1)
    assert default_padmap("Some-v0", 3).joystick is None  # a raw joystick's default covers two dimensions
    with pytest.raises(ValueError, match="no default pad map for 7 action dimensions: pass one with --pad-map"):
        default_padmap("Some-v0", 7)


@pytest.mark.parametrize(
    "mapping, message",
    [
        ({}, "at least one control"),
        ([1, 2], "a table of control"),
        ({"dpad_left": [1, 1]}, "dimension 1 does not exist"),
        ({"dpad_left": [0, 2]}, "sign must be"),
        ({"dpad_left": "more"}, "expected [dimension, sign]"),
        ({"dpad_left": [0, True]}, "expected [dimension, sign]"),
        ({"left_stick": [0, 1]}, "unknown control 'left_stick': use a game controller's"),
        ({"button300": [0, 1]}, "unknown control"),
        ({"start": [0, 1]}, "'start' is the pause / resume button unless the map says otherwise"),
        ({"dpad_left": [0, 1], "button3": [0, -1]}, "not both: 'dpad_left' and 'button3'"),
        ({"dpad_left": [0, 1], "dead_zone": 1.5}, "dead_zone: expected a fraction"),
        ({"dpad_left": [0, 1], "dead_zone": True}, "dead_zone: expected a fraction"),
        ({"dpad_left": [0, 1], "session": {"stop": "a"}}, "unknown role 'stop'"),
        ({"dpad_left": [0, 1], "session": "start"}, "session: expected a table"),
        ({"dpad_left": [0, 1], "session": {"pause": "knob"}}, "'knob' is not a control"),
        ({"dpad_left": [0, 1], "session": {"pause": 3}}, "expected a control's name"),
        ({"dpad_left": [0, 1], "session": {"pause": "dpad_left"}}, "cannot both correct and pause / resume"),
        ({"dpad_left": [0, 1], "session": {"pause": "back"}}, "cannot both pause / resume and end the episode"),
    ],
)
def test_bad_pad_maps_are_explained(mapping, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        parse_padmap(mapping, 1)


def test_a_map_may_choose_its_session_buttons_dead_zone_and_raw_names():
    padmap = parse_padmap({"a": [0, 1], "b": [0, -1], "dead_zone": 0.3,
                           "session": {"pause": "y", "end_session": ""}}, 1)
    assert padmap.session == {"pause": "y", "end_session": "", "end_episode": "back"}
    assert padmap.dead_zone == 0.3 and padmap.reads == "controller"
    raw = parse_padmap({"AXIS2_PLUS": [0, 1], "button5": [0, -1], "session": {"pause": "button9"}}, 1)
    assert raw.reads == "joystick" and raw.bindings == {"axis2_plus": (0, 1), "button5": (0, -1)}
    assert raw.session["pause"] == "button9" and raw.session["end_episode"] == "button1"
    assert raw.controls == {"axis2_plus", "button5", "button9", "button1", "button2"}


def test_pad_map_files(tmp_path):
    toml = tmp_path / "pad.toml"
    toml.write_text('a = [0, -1]\ny = [0, 1]\ndead_zone = 0.4\n\n[session]\nend_session = "right_shoulder"\n')
    padmap = load_padmap(toml, 1)
    assert padmap.bindings == {"a": (0, -1), "y": (0, 1)} and padmap.session["end_session"] == "right_shoulder"
    js = tmp_path / "pad.json"
    js.write_text('{"dpad_up": [0, 1], "dpad_down": [0, 5]}')
    with pytest.raises(ValueError, match="pad.json: control 'dpad_down'"):
        load_padmap(js, 1)
    broken = tmp_path / "broken.toml"
    broken.write_text("a = [0,")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_padmap(broken, 1)
    with pytest.raises(ValueError, match="no such pad-map file"):
        load_padmap(tmp_path / "missing.toml", 1)


def test_the_readmes_pad_map_is_valid(tmp_path):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("### Teaching with a gamepad", 1)[1].split("\n### ", 1)[0]
    example = tmp_path / "my-pad.toml"
    example.write_text(re.search(r"```toml\n(.*?)```", section, re.S).group(1))
    padmap = load_padmap(example, 2)
    assert padmap.bindings["right_trigger"] == (1, 1) and padmap.dead_zone == 0.35
    assert padmap.session == {"end_session": "y", "pause": "start", "end_episode": "back"}


def test_the_map_reads_as_words():
    text = describe_padmap(default_padmap("lunarlander", 2), missing={"guide"})
    assert "d-pad up / left stick up" in text and "more main engine" in text
    assert "Guide (not on this pad)  end the session" in text and "past 50% of its range" in text
    assert [control_label(n) for n in ("a", "start", "left_shoulder", "button3", "hat0_left", "axis1_minus")] == \
        ["A", "Start", "left shoulder", "button 3", "hat 0 left", "axis 1 −"]


def test_the_names_are_sdls_numbers():
    pygame = pytest.importorskip("pygame")
    from teachers.gamepad import _AXES, _BUTTONS

    for name, constant in (("a", "A"), ("back", "BACK"), ("guide", "GUIDE"), ("start", "START"),
                           ("left_stick_click", "LEFTSTICK"), ("right_shoulder", "RIGHTSHOULDER"),
                           ("dpad_up", "DPAD_UP"), ("dpad_right", "DPAD_RIGHT")):
        assert _BUTTONS[name] == getattr(pygame, f"CONTROLLER_BUTTON_{constant}")
    assert _AXES["left_stick_up"][0] == pygame.CONTROLLER_AXIS_LEFTY
    assert _AXES["right_trigger"][0] == pygame.CONTROLLER_AXIS_TRIGGERRIGHT
    assert max(_BUTTONS.values()) == pygame.CONTROLLER_BUTTON_MAX - 1 and len(CONTROLLER_CONTROLS) == 31


# ------------------------------------------------------------------------------------ SDL's virtual pads
@pytest.fixture(scope="module")
def sdl():
    with pytest.MonkeyPatch.context() as env:  # the environment is restored when the module is done
        for name, value in HEADLESS.items():
            if name not in os.environ:
                env.setenv(name, value)
        pygame = pytest.importorskip("pygame")
        from pygame._sdl2 import controller

        pygame.display.init()
        pygame.joystick.init()
        controller.init()
        lib, why = load_sdl()
        if lib is None:
            pytest.skip(why)
        yield lib


@pytest.fixture
def pads(sdl):
    """Plugs virtual pads in; every one left is pulled out, and every teacher made with ``teacher`` closed."""
    import pygame
    from pygame._sdl2 import controller

    made, teachers = [], []

    def pad(**kwargs):
        made.append(VirtualPad(sdl, lock=SDL_LOCK, **kwargs))
        return made[-1]

    def teacher(padmap, **kwargs):
        kwargs.setdefault("listen", False)
        kwargs.setdefault("stream", io.StringIO())
        teachers.append(GamepadTeacher(padmap, **kwargs))
        return teachers[-1]

    pygame.display.init()
    pygame.joystick.init()
    controller.init()
    pygame.event.clear()
    pad.teacher = teacher
    yield pad
    for t in teachers:
        t.close()
    for p in made:
        p.detach()
    pygame.event.clear()


def test_no_pad_is_one_clear_error(pads):
    with pytest.raises(GamepadUnavailable, match=r"found no gamepad: SDL 2\.\d+\.\d+ \(through pygame-ce .*\) sees no "
                                                 r"joystick.*--teacher keyboard"):
        pads.teacher(default_padmap("pendulum", 1))


def test_the_pad_is_named_and_can_be_chosen(pads):
    pads(name="First Pad", product_id=1)
    pads(name="Second Pad", product_id=2)
    teacher = pads.teacher(default_padmap("pendulum", 1))
    assert teacher.pad_info()["name"] == "First Pad" and teacher.pad_api == "game controller"
    chosen = pads.teacher(default_padmap("pendulum", 1), pad="second")
    assert chosen.pad_name == "Second Pad" and len(chosen.pad_guid) == 32 and chosen.pad_guid != teacher.pad_guid
    assert pads.teacher(default_padmap("pendulum", 1), pad=chosen.pad_guid.upper()).pad_name == "Second Pad"
    with pytest.raises(GamepadUnavailable, match=r"no gamepad matches 'xbox': .*'First Pad' \(GUID [0-9a-f]{32}, a "
                                                 r"game controller\); 'Second Pad'"):
        pads.teacher(default_padmap("pendulum", 1), pad="xbox")


def test_a_press_corrects_once_and_opposites_cancel(pads):
    pad = pads()
    clock = FakeClock()
    teacher = pads.teacher(default_padmap("cartpole", 1), clock=clock)
    pad.button("dpad_right", True)  # a tap between two steps (SDL's virtual pad reports the state at each pump)
    teacher.poll()
    pad.button("dpad_right", False)
    teacher.poll()
    assert teacher.advise(None, action()).h.tolist() == [1]
    clock.now += 1
    assert teacher.advise(None, action()).h.tolist() == [0]
    pad.button("dpad_left", True)
    pad.axis("leftx", 0.9)
    teacher.poll()
    assert teacher.advise(None, action()).h.tolist() == [0] and teacher.presses == 3
    feedback = teacher.advise(None, action())
    assert feedback.sources == ("",)


def test_held_controls_correct_at_the_pace(pads):
    pad = pads()
    clock = FakeClock()
    teacher = pads.teacher(default_padmap("pendulum", 1), correction_hz=10, clock=clock)
    pad.button("dpad_left", True)
    teacher.poll()
    given = []
    for step in range(30):  # 0.3 s of holding at 100 steps/s
        clock.now = step * 0.01
        teacher.poll()
        given.append(int(teacher.advise(None, action()).h[0]))
    assert given.count(1) == 3 and given[0] == 1 and set(given) == {0, 1} and teacher.presses == 1
    pad.button("dpad_left", False)
    teacher.poll()
    clock.now = 1.0
    assert teacher.advise(None, action()).h.tolist() == [0]
    assert teacher.advise(None, action()).sources == ("",)


def test_the_stick_corrects_two_dimensions_at_once(pads):
    pad = pads()
    clock = FakeClock()
    teacher = pads.teacher(default_padmap("lunarlander", 2), clock=clock)
    pad.axis("leftx", -0.75)
    pad.axis("lefty", -0.75)  # up and to the left: more main engine, move left
    teacher.poll()
    feedback = teacher.advise(None, action(2))
    assert feedback.h.tolist() == [1, -1] and feedback.sources == ("person", "person")
    pad.axis("leftx", 0.0)
    pad.axis("lefty", 0.0)
    pad.button("dpad_down", True)
    pad.button("dpad_right", True)
    teacher.poll()
    clock.now = 1.0
    assert teacher.advise(None, action(2)).h.tolist() == [-1, 1]


def test_the_sticks_dead_zone(pads):
    pad = pads()
    clock = FakeClock()
    teacher = pads.teacher(default_padmap("cartpole", 1), clock=clock)

    def stick(x):
        pad.axis("leftx", x)
        teacher.poll()
        clock.now += 1.0
        return int(teacher.advise(None, action()).h[0])

    assert [stick(x) for x in (0.2, 0.45, 0.55, 0.47, 0.42, 0.52, -0.3, -0.6)] == [0, 0, 1, 1, 0, 1, 0, -1]
    assert teacher.presses == 3  # a stick resting just past the dead-zone does not flicker on and off
    looser = pads.teacher(parse_padmap({"left_stick_right": [0, 1], "dead_zone": 0.2}, 1), clock=clock)
    pad.axis("leftx", 0.0)
    looser.poll()
    pad.axis("leftx", 0.3)
    looser.poll()
    assert looser.advise(None, action()).h.tolist() == [1]


def test_triggers_and_shoulders_of_the_generic_map(pads):
    pad = pads()
    teacher = pads.teacher(default_padmap("Some-v0", 6))
    pad.axis("righttrigger", 0.8)
    pad.button("left_shoulder", True)
    pad.axis("righty", -0.9)
    teacher.poll()
    assert teacher.advise(None, action(6)).h.tolist() == [0, 0, 0, 1, -1, 1]


def test_the_buttons_steer_the_session(pads):
    pad = pads()
    teacher = pads.teacher(default_padmap("cartpole", 1))

    def press(button):
        pad.button(button, True)
        teacher.poll()
        pad.button(button, False)
        teacher.poll()

    press("start")
    assert teacher.control.paused
    press("dpad_right")  # pressed during the pause: corrects nothing
    press("start")
    assert not teacher.control.paused
    assert teacher.advise(None, action()).h.tolist() == [0]
    press("back")
    assert teacher.control.end_episode and not teacher.control.end_session
    press("guide")
    assert teacher.control.end_session


def test_an_episode_waits_for_the_pads_start_button(pads):
    pad = pads()
    out = io.StringIO()
    teacher = pads.teacher(default_padmap("pendulum", 1), start=EpisodeStart("paused", stream=out))
    teacher.reset(0)
    assert teacher.control.paused and "episode 1: press Start when ready" in out.getvalue()
    pad.button("start", True)
    teacher.poll()
    assert not teacher.control.paused


def test_unplugging_pauses_and_plugging_in_resumes(pads):
    pad = pads()
    out = io.StringIO()
    teacher = pads.teacher(default_padmap("cartpole", 1), stream=out)
    pad.button("dpad_right", True)
    teacher.poll()
    pad.detach()
    teacher.poll()
    lines = out.getvalue().split()
    assert teacher.control.paused and not teacher.connected and teacher.unplugged == 1
    assert out.getvalue().strip() == ("gpc: the gamepad 'gpc test pad' was disconnected: the session is paused "
                                      "until a pad is back")
    assert teacher.advise(None, action()).h.tolist() == [0]  # what was held is let go
    teacher.poll()
    assert out.getvalue().split() == lines  # said once
    pad.attach()
    teacher.poll()
    assert teacher.connected and not teacher.control.paused
    assert out.getvalue().strip().endswith("gpc: the gamepad 'gpc test pad' is connected: resuming")
    # paused by the person before the pad went: it stays paused when the pad is back
    pad.button("start", True)
    teacher.poll()
    pad.detach()
    teacher.poll()
    pad.attach()
    teacher.poll()
    assert teacher.control.paused and teacher.unplugged == 2
    assert out.getvalue().strip().endswith("(the session stays paused: press Start to go on)")


def test_a_pad_that_cannot_teach_is_named_when_plugged_in(pads):
    pad = pads()
    out = io.StringIO()
    teacher = pads.teacher(parse_padmap({"dpad_right": [0, 1]}, 1), stream=out)
    pad.detach()
    teacher.poll()
    pads(name="arcade stick", controller=False)
    teacher.poll()
    assert not teacher.connected and teacher.control.paused
    assert out.getvalue().strip().endswith("gpc: 'arcade stick' was connected, but it is a raw joystick and the pad "
                                           "map names game-controller controls (--pad-map FILE with a raw joystick's "
                                           "names reads it): the session stays paused")


def test_a_raw_joystick_is_read_with_the_maps_counterpart(pads):
    pad = pads(name="arcade stick", controller=False)
    clock = FakeClock()
    teacher = pads.teacher(default_padmap("lunarlander", 2), clock=clock)
    assert teacher.pad_api == "joystick" and teacher.keymap.reads == "joystick"
    assert "hat 0 up / axis 1 −" in teacher.describe()
    pad.hat("up", "right")
    teacher.poll()
    assert teacher.advise(None, action(2)).h.tolist() == [1, 1]
    pad.hat()
    pad.axis(0, -0.8)
    teacher.poll()
    clock.now = 1.0
    assert teacher.advise(None, action(2)).h.tolist() == [0, -1]
    pad.button("button0", True)
    teacher.poll()
    assert teacher.control.paused
    pad.button("button2", True)
    teacher.poll()
    assert teacher.control.end_session


def test_a_game_controller_can_be_read_raw_and_a_raw_pad_needs_a_raw_map(pads, tmp_path):
    pad = pads()
    raw = pads.teacher(parse_padmap({"button14": [0, 1], "session": {"pause": "button6"}}, 1))
    assert raw.pad_api == "joystick"
    pad.button("dpad_right", True)  # button 14 of SDL's virtual game controller
    pad.button("start", True)
    raw.poll()
    assert raw.advise(None, action()).h.tolist() == [1] and raw.control.paused
    pads(name="arcade stick", controller=False)
    with pytest.raises(GamepadUnavailable, match="the pad map names game-controller controls: write a pad map with a "
                                                 "raw joystick's names .* SDL_GAMECONTROLLERCONFIG"):
        pads.teacher(parse_padmap({"dpad_right": [0, 1]}, 1), pad="arcade")
    # a map with controls the pad lacks says so
    pads(name="small pad", buttons=("a", "b", "back", "start", "dpad_up", "dpad_down", "dpad_left", "dpad_right"),
         product_id=7)
    small = pads.teacher(default_padmap("pendulum", 1), pad="small")
    assert "Guide (not on this pad)" in small.describe()


def test_a_new_map_for_the_next_run(pads):
    pads(name="arcade stick", controller=False)
    teacher = pads.teacher(default_padmap("pendulum", 1))
    teacher.keymap = default_padmap("lunarlander", 2)
    assert teacher.keymap.action_dim == 2 and teacher.keymap.reads == "joystick"
    with pytest.raises(ValueError, match="not a game controller"):
        teacher.keymap = parse_padmap({"dpad_up": [0, 1]}, 1)
    with pytest.raises(TypeError, match="needs a PadMap"):
        teacher.keymap = default_keymap("pendulum", 1)
    assert teacher.keymap.action_dim == 2


def test_the_video_subsystem_going_keeps_the_pad(pads):
    import pygame

    pad = pads()
    out = io.StringIO()
    teacher = pads.teacher(default_padmap("cartpole", 1), stream=out)
    opened = teacher._pad
    pygame.display.quit()  # gymnasium's renderers do this before pygame.quit()
    teacher.poll()
    pad.button("dpad_right", True)
    teacher.poll()
    assert teacher._pad is opened and pygame.display.get_init() and out.getvalue() == ""
    assert teacher.advise(None, action()).h.tolist() == [1]


@pytest.mark.parametrize("how", ["pygame.quit", "SDL_Quit"])
def test_sdl_shut_down_under_the_teacher(pads, how):
    """An environment's close() calls pygame.quit(): the teacher starts SDL again and finds its pad quietly."""
    import gc

    import pygame

    pad = pads()
    out = io.StringIO()
    teacher = pads.teacher(default_padmap("cartpole", 1), stream=out)
    pygame.init()  # as gymnasium's renderers do: from now on pygame.quit() shuts SDL down (SDL_Quit)
    if how == "pygame.quit":
        pygame.quit()  # what those renderers do on close()
    else:
        pygame.quit.__wrapped__()  # SDL going down without the teacher being told first
    assert not pad.sdl.SDL_WasInit(0x200)  # the joysticks (and the virtual pad) are gone
    pad.forget()
    pygame.joystick.init()
    pad.attach()  # a real pad is found again as SDL starts; a virtual one must be plugged in again
    teacher.poll()
    gc.collect()  # what pointed into the old SDL must not be closed through a dangling pointer
    assert teacher.connected and not teacher.control.paused and out.getvalue() == ""
    pad.button("dpad_right", True)
    teacher.poll()
    assert teacher.advise(None, action()).h.tolist() == [1]
    # SDL down and the pad not there when it starts again: the pad was lost
    pygame.init()
    pygame.quit()
    pad.forget()
    teacher.poll()
    assert not teacher.connected and teacher.control.paused and "disconnected" in out.getvalue()
    pygame.joystick.init()
    pad.attach()
    teacher.poll()
    assert teacher.connected and not teacher.control.paused and out.getvalue().strip().endswith("resuming")


def test_environments_closing_beside_the_teachers_thread(pads):
    """gymnasium's renderers shut SDL down on close() while the thread pumps: nothing crashes, the pad comes back."""
    pad = pads()
    teacher = pads.teacher(default_padmap("pendulum", 1), listen=True, poll_hz=1000)
    replugged = 0
    for i in range(12):
        env = gpc.make_env("pendulum", render_mode="rgb_array")
        env.reset(seed=i)
        env.render()
        env.close()  # pygame.quit(), while the thread may be pumping
        replugged += pad.replug_if_gone()
    assert replugged >= 1
    pad.button("dpad_left", True)
    assert wait_for(lambda: teacher.connected and teacher._held == {"dpad_left"}, timeout=2)
    assert not teacher.control.paused and teacher.pad_name == "gpc test pad"


def test_the_thread_hears_the_pad_and_stops_on_close(pads):
    pad = pads()
    teacher = pads.teacher(default_padmap("cartpole", 1), listen=True, poll_hz=200)
    thread = teacher._thread
    assert thread.is_alive()
    pad.button("start", True)
    assert wait_for(lambda: teacher.control.paused, timeout=2)
    teacher.close()
    assert not thread.is_alive()
    teacher.close()  # twice is fine
    with pytest.raises(RuntimeError, match="gone wrong"), \
            pads.teacher(default_padmap("cartpole", 1), listen=True) as inside:
        thread = inside._thread
        raise RuntimeError("gone wrong")
    assert not thread.is_alive()
    assert not [t for t in threading.enumerate() if t.name == "gpc-gamepad"]


def test_a_person_on_a_pad_teaches_through_the_loop(pads):
    pad = pads()
    clock = FakeClock()

    def ticking():
        clock.now += 0.06  # every other step a held control's beat (0.1 s) comes round
        return clock.now

    env = gpc.make_env("pendulum")
    teacher = pads.teacher(default_padmap("pendulum", 1), listen=True, poll_hz=200, clock=ticking)
    pad.button("dpad_left", True)
    assert wait_for(lambda: teacher._held == {"dpad_left"}, timeout=2)
    history = gpc.teach(env, gpc.make_learner("coach", env), teacher, 1, seed=0, max_steps=20)
    env.close()
    assert len(history.episodes) == 1 and history.episodes[0].steps == 20
    assert len(history.corrections) == 10 and all(c.sources == ("person",) for c in history.corrections)
    assert all(c.h.tolist() == [1] for c in history.corrections)  # left pushes the top left: +torque
    # with the oracle: the person's held control wins, the oracle speaks where the person does not
    mixed = MixedTeacher(OracleTeacher.for_env("pendulum", env, feedback_rate=1.0, seed=0), teacher)
    twin = OracleTeacher.for_env("pendulum", env, feedback_rate=1.0, seed=0)
    spinning = np.array([1.0, 0.0, 4.0])
    oracle_says = twin.advise(spinning, action()).h.tolist()
    assert oracle_says == [-1]  # upright and spinning: the reference brakes, the oracle asks for less
    clock.now += 1.0
    assert mixed.advise(spinning, action()).sources == ("person",)
    pad.button("dpad_left", False)
    assert wait_for(lambda: not teacher._held, timeout=2)
    feedback = mixed.advise(spinning, action())
    assert feedback.h.tolist() == oracle_says and feedback.sources == ("oracle",)


def test_pad_info_is_json_for_the_recording(pads):
    pads(name="Pad “quoted” ü")
    teacher = pads.teacher(default_padmap("pendulum", 1))
    assert json.loads(json.dumps(teacher.pad_info()))["name"] == "Pad “quoted” ü"
    assert isinstance(teacher.keymap, PadMap)


# ------------------------------------------------------------------------------------ through the command line
@pytest.fixture
def built(monkeypatch):
    """The gamepad teachers the command line builds, for a test that drives the pad while a command runs."""
    import teachers.gamepad as gamepad

    made = []

    class Kept(gamepad.GamepadTeacher):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(gamepad, "GamepadTeacher", Kept)
    return made


def gpc_main(*argv):
    from gpc.app.cli import main

    return main([*argv, *(("--viewer", "none") if argv[0] in ("teach", "study") else ())])


def pumped():
    """SDL takes a virtual pad's new state at its next event pump: pump before a command opens the pad, so that what
    is held counts as held from the first step."""
    import pygame

    with SDL_LOCK:
        pygame.event.pump()


FAST = ("--episodes", "1", "--fps", "100", "--correction-hz", "1e6", "--start", "now")  # a held control: every step


def test_a_session_on_the_pad_is_named_recorded_and_inspected(pads, tmp_path, capsys):
    """Lunar Lander's frames are rendered for the recording while the stick, pushed up and left, works both
    engines at once: every step corrects both dimensions, and the pad is in the header, the JSON and `gpc inspect`."""
    pad = pads(name="Lander Pad")
    pad.axis("leftx", -0.9)
    pad.axis("lefty", -0.9)  # SDL's y grows downwards: up
    pumped()
    save = tmp_path / "pad.rrd"
    assert gpc_main("teach", "lunarlander", "--teacher", "gamepad", *FAST, "--max-steps", "12", "--save", str(save),
                    "--json") == 0
    out, err = capsys.readouterr()
    session = json.loads(out)
    assert session["teacher"] == "gamepad" and session["pad"]["name"] == "Lander Pad"
    assert session["pad"]["api"] == "game controller" and len(session["pad"]["guid"]) == 32
    assert session["pad_unplugged"] == 0 and session["steps"] == 12 and session["corrections"] == 24
    assert f"the gamepad 'Lander Pad' (game controller, GUID {session['pad']['guid']}; 100 steps per second):" in err
    assert "d-pad up / left stick up  more main engine" in err and "Start  pause / resume" in err
    assert "with gpc (preset tuned), gamepad (pad 'Lander Pad', read as a game controller), credit" in err
    assert "dashboard worker failed" not in err
    from viz.inspect import read_session

    h = read_session(save).rows[:, -2:]  # the recording's log: what the learner was told, step by step
    assert h.shape == (12, 2) and (h == [1, -1]).all()  # more main engine, and left
    assert gpc_main("inspect", str(save)) == 0
    printed = capsys.readouterr().out
    assert f"  pad          'Lander Pad' (game controller, GUID {session['pad']['guid']})" in printed
    assert "gamepad (pad 'Lander Pad', read as a game controller)" in printed


def test_an_unplugged_pad_pauses_the_session_and_is_counted(pads, built, capsys):
    pad = pads()
    pad.button("dpad_left", True)
    replugged = threading.Event()

    def unplug_and_replug():
        assert wait_for(lambda: built and built[0]._last_given, timeout=20)  # it is teaching
        pad.detach()
        assert wait_for(lambda: built[0].control.paused, timeout=5)
        pad.attach()
        pad.button("dpad_left", True)
        replugged.set()

    driver = threading.Thread(target=unplug_and_replug, daemon=True)
    driver.start()
    assert gpc_main("teach", "pendulum", "--teacher", "gamepad", "--episodes", "1", "--fps", "50", "--start", "now",
                    "--max-steps", "40", "--no-record", "--json") == 0
    driver.join(5)
    out, err = capsys.readouterr()
    session = json.loads(out)
    assert replugged.is_set() and session["pad_unplugged"] == 1 and session["steps"] == 40
    assert "gpc: the gamepad 'gpc test pad' was disconnected: the session is paused until a pad is back" in err
    assert "gpc: the gamepad 'gpc test pad' is connected: resuming" in err
    assert session["corrections"] >= 2  # held before and after


def test_the_oracle_with_a_person_on_the_pad(pads, capsys):
    pads().button("dpad_left", True)
    pumped()
    assert gpc_main("teach", "pendulum", "--teacher", "mixed", "--person", "gamepad", *FAST, "--max-steps", "8",
                    "--no-record", "--json") == 0
    out, err = capsys.readouterr()
    session = json.loads(out)
    assert session["person"] == "gamepad" and session["pad"]["name"] == "gpc test pad"
    assert session["corrections"] == 8 and "corrections: 8 corrections by you, 0 by the oracle" in err
    assert "mixed (a person on the gamepad 'gpc test pad', read as a game controller) γ 0.05" in err


@pytest.mark.parametrize("argv, plugged, message", [
    ((), False, r"gpc: error: the gamepad teacher found no gamepad: SDL 2\.\d+\.\d+ \(through pygame-ce [^)]*\) sees "
                r"no joystick.*; plug a pad in"),
    (("--pad", "8bitdo"), False, r"gpc: error: the gamepad teacher found no gamepad \(looking for '8bitdo'\): SDL"),
    (("--pad", "xbox"), True, r"gpc: error: no gamepad matches 'xbox': .* sees 'gpc test pad' \(GUID [0-9a-f]{32}"),
    (("--pad-map", "{bad}"), True, r"gpc: error: .*bad\.toml: control 'dpad_left': dimension 3 does not exist \(the "
                                   r"action has 1\)"),
    (("--pad-map", "{missing}"), True, r"gpc: error: .*missing\.toml: no such pad-map file"),
    (("--keys", "{bad}"), True, r"gpc: error: --keys .*bad\.toml is a keyboard's map, and a gamepad teaches here: give "
                                r"the pad's map with --pad-map FILE"),
])
def test_what_the_pad_cannot_do_is_one_line_and_exit_2(pads, tmp_path, capsys, argv, plugged, message):
    if plugged:
        pads()
    (tmp_path / "bad.toml").write_text("dpad_left = [3, 1]\n")
    argv = [a.format(bad=tmp_path / "bad.toml", missing=tmp_path / "missing.toml") for a in argv]
    assert gpc_main("teach", "pendulum", "--teacher", "gamepad", "--no-record", *argv) == 2
    err = capsys.readouterr().err
    assert re.match(message, err) and err.count("\n") == 1


STUDY = """
[study]
name = "pad"
practice_runs = 0
recorded_runs = 1
episodes = 1
max_steps = 10
[pacing]
pendulum = 100
[[condition]]
env = "pendulum"
learner = "gpc"
"""


def test_a_study_run_on_the_pad(pads, built, tmp_path, capsys, monkeypatch):
    """A participant presses Start to begin and to start the run's episode, teaches with the d-pad held, and answers
    the questionnaire; the run stores the pad."""
    pad = pads(name="Study Pad")
    pad.button("dpad_left", True)
    (tmp_path / "study.toml").write_text(STUDY)
    monkeypatch.setattr("sys.stdin", io.StringIO("40\n" * 7))  # the questionnaire's seven answers
    done = threading.Event()

    def press_start_when_paused():  # what a participant does at each "press Start"
        assert wait_for(lambda: built, timeout=20)
        teacher = built[0]
        while not done.is_set():
            if teacher.control.paused:
                pad.button("start", True)
                wait_for(lambda: "start" in teacher._held, timeout=2)
                pad.button("start", False)
                wait_for(lambda: "start" not in teacher._held, timeout=2)
            time.sleep(0.01)

    driver = threading.Thread(target=press_start_when_paused, daemon=True)
    driver.start()
    try:
        assert gpc_main("study", "run", str(tmp_path / "study.toml"), "--participant", "P1", "--out",
                        str(tmp_path / "out"), "--teacher", "gamepad", "--pad", "study") == 0
    finally:
        done.set()
        driver.join(5)
    err = capsys.readouterr().err
    assert "On the gamepad, Start: pause / resume, Back: end the episode, Guide: end the session.\nPress Start to " \
           "begin." in err
    assert "The gamepad 'Study Pad' (game controller, GUID " in err and "d-pad left / left stick left" in err
    assert "episode 1 of 1: press Start when ready" in err and "Thank you: P1 has finished pad." in err
    run = json.loads(next((tmp_path / "out" / "P1").glob("*/run.json")).read_text())
    assert run["complete"] and run["pad"]["name"] == "Study Pad" and run["pad_unplugged"] == 0
    assert run["episodes"][0]["person_corrections"] >= 1 and run["questionnaire"]["mental"] == 40
    from viz.inspect import summarize

    assert summarize(next((tmp_path / "out" / "P1").glob("*/recording.rrd")))["session"]["pad"]["name"] == "Study Pad"


def test_a_fork_waits_for_the_pads_thread_to_leave_sdl(pads):
    """The dashboard's worker is forked beside the teacher's thread: a fork while that thread is inside SDL must not
    leave the child with SDL held by a thread it does not have (the child's pygame.quit() would hang)."""
    import multiprocessing

    import pygame

    pads()
    pads.teacher(default_padmap("pendulum", 1))
    inside, leave = threading.Event(), threading.Event()

    def in_sdl():
        with SDL_LOCK:  # as the teacher's thread holds it while it pumps SDL's events
            inside.set()
            leave.wait(5)

    thread = threading.Thread(target=in_sdl)
    thread.start()
    inside.wait(5)
    threading.Timer(0.2, leave.set).start()  # the fork below waits for this
    child = multiprocessing.get_context("fork").Process(target=pygame.quit)  # a rendering env's close() in the worker
    child.start()
    child.join(10)
    thread.join(5)
    alive = child.is_alive()
    if alive:
        child.kill()
    assert not alive and child.exitcode == 0
