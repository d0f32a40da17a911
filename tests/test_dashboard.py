import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gpc
from gpc.envs import ENVS
from teachers import REFERENCES, OracleTeacher
from viz import LearnerMaps, RerunDashboard
from viz.blueprint import make_blueprint
from viz.inspect import read_blueprint, read_component, read_scalars, summarize
from viz.scales import scale_for
from viz.stream import Sinks, open_stream

RERUN = str(Path(sys.executable).with_name("rerun"))
FIXTURE = Path(__file__).parent / "fixtures" / "pendulum-rerun-0.41.rrd"


def recording_to(path, learner, env_name="pendulum", **kwargs):
    """The dashboard as `gpc teach` builds it, recording to ``path``."""
    blueprint = make_blueprint(ENVS[env_name], learner.action_low.size, is_gp=learner.has_gp_maps,
                               map_size=kwargs.get("map_size", 64), with_keys=bool(kwargs.get("keys_text")),
                               scene_size={"pendulum": (250.0, 250.0), "cartpole": (300.0, 200.0)}.get(env_name))
    return RerunDashboard(ENVS[env_name], open_stream(Sinks(save=path), blueprint), **kwargs)


def record(tmp_path, env_name="pendulum", episodes=2, rate=0.3, max_steps=None, **kwargs):
    env = gpc.make_env(env_name, render_mode="rgb_array")
    learner = gpc.make_learner("gpc", env)
    teacher = OracleTeacher.for_env(env_name, env, feedback_rate=rate, seed=0)
    path = tmp_path / f"{env_name}.rrd"
    dashboard = recording_to(path, learner, env_name, **kwargs)
    history = gpc.teach(env, learner, teacher, episodes, seed=0, observers=[dashboard], max_steps=max_steps)
    env.close()
    return path, history, learner


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory):
    """One Pendulum session (2 episodes) that several tests read: (path, history, learner)."""
    return record(tmp_path_factory.mktemp("pendulum"))


@pytest.fixture(scope="module")
def lunar(tmp_path_factory):
    """One short Lunar Lander session (3 episodes of at most 60 steps, 16-point maps) that several tests read."""
    return record(tmp_path_factory.mktemp("lunar"), "lunarlander", episodes=3, rate=0.4, max_steps=60, map_size=16)


def depth_images(path, entity):
    """The logged values of a DepthImage entity (float16 maps as the viewer gets them), with their steps."""
    steps, buffers = read_component(path, entity, "DepthImage:buffer")
    _, formats = read_component(path, entity, "DepthImage:format")
    images = [np.frombuffer(bytes(b[0]), dtype=np.float16).reshape(f[0]["height"], f[0]["width"])
              for b, f in zip(buffers, formats, strict=True)]
    return steps, images


def labelled_points(path, entity, static=False):
    """A Points2D entity's rows as (step, [(x, y, label), ...])."""
    steps, positions = read_component(path, entity, "Points2D:positions", static=static)
    _, labels = read_component(path, entity, "Points2D:labels", static=static)
    return [(step, [(p[0], p[1], text) for p, text in zip(pos, lab, strict=True)])
            for step, pos, lab in zip(steps, positions, labels, strict=True)]


def view_names(path):
    return {v["ViewBlueprint:display_name"] for k, v in read_blueprint(path).items()
            if "ViewBlueprint:display_name" in v}


LAYOUT = {
    "/env/scene/rod": "LineStrips2D",  # Pendulum is drawn from its observations (viz.frames.Scene)
    "/env/scene/pivot": "Points2D",
    "/maps/policy/a0": "DepthImage",
    "/maps/policy_uncertainty/a0": "DepthImage",
    "/maps/human_uncertainty/a0": "DepthImage",
    "/maps/learning_rate/a0": "DepthImage",
    "/maps/human_state_action/a0": "DepthImage",
    "/maps/human_state_action/a0/policy": "LineStrips2D",
    "/maps/trajectory": "LineStrips2D",
    "/maps/dictionary/a0": "Points2D",
    "/maps/feedback/a0": "Points2D",
    "/maps/axes": "Points2D",
    "/curves/return": "Scalars",
    "/curves/corrections": "Scalars",
    "/curves/learning_rate": "Scalars",
    "/curves/dictionary_size": "Scalars",
    "/curves/query_probability": "Scalars",
    "/events/feedback/a0": "TextLog",
    "/about": "TextDocument",
}


def test_recording_has_the_whole_layout_and_matches_the_history(pendulum):
    path, history, learner = pendulum
    summary = summarize(path)
    for entity, archetype in LAYOUT.items():
        assert entity in summary["entities"], entity
        assert archetype in summary["entities"][entity]["archetypes"], (entity, summary["entities"][entity])
    steps = sum(e.steps for e in history.episodes)
    rows = {e: info["rows"] for e, info in summary["entities"].items()}
    assert rows["/env/scene/rod"] == steps + 1  # frame_hz=0: every frame (+ the static style)
    assert rows["/events/feedback/a0"] == len(history.corrections)
    assert rows["/curves/learning_rate"] == len(history.corrections) + 1  # + the static style
    assert rows["/curves/query_probability"] == steps + 1
    assert 2 <= rows["/maps/policy/a0"] <= len(history.corrections) + 3
    assert summary["episodes"] == 2 and summary["timelines"] == ["episode", "step", "wall"]
    assert summary["has_blueprint"]
    import rerun as rr

    assert summary["rerun"]["made_with"] == rr.__version__ and summary["rerun"]["action"] == "same"
    np.testing.assert_allclose(summary["returns"], history.returns)
    assert summary["corrections"] == sum(int(e.corrections.sum()) for e in history.episodes)
    assert summary["dictionary_size"] == learner.dictionary_size()
    episodes, returns = read_scalars(path, "curves/return")
    np.testing.assert_array_equal(episodes, [0, 1])
    np.testing.assert_allclose(returns[:, 0], history.returns)
    verify = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr


def test_two_action_dimensions_get_two_sets_of_maps(lunar):
    path, history, _ = lunar
    summary = summarize(path)
    entities = summary["entities"]
    for kind in ("policy", "human_uncertainty", "learning_rate", "human_state_action"):
        assert f"/maps/{kind}/a0" in entities and f"/maps/{kind}/a1" in entities
    assert "EncodedImage" in entities["/env/frame"]["archetypes"]  # an env we do not draw: its own frames
    # A line per correction and action dimension, in that dimension's tab
    per_dimension = [sum(int(c.h[j] != 0) for c in history.corrections) for j in range(2)]
    assert [entities[f"/events/feedback/a{j}"]["rows"] for j in range(2)] == per_dimension
    assert summary["feedback_events"] == summary["corrections"] == sum(per_dimension)
    names = view_names(path)
    assert {"feedback events · main engine", "feedback events · lateral engine"} <= names


def test_maps_equal_the_learner_evaluated_on_the_slice():
    env = gpc.make_env("cartpole")
    learner = gpc.make_learner("gpc", env)
    maps = LearnerMaps(learner, ENVS["cartpole"], size=16)
    teacher = OracleTeacher.for_env("cartpole", env, feedback_rate=0.5, seed=1)
    gpc.teach(env, learner, teacher, 2, seed=1)
    frame = maps.frames(force_human=True)[0]
    states = maps.grid.states
    mean, std = learner.predict_policy(states)
    np.testing.assert_allclose(frame.policy.ravel(), mean[:, 0], atol=1e-5)
    np.testing.assert_allclose(frame.policy_std.ravel(), std[:, 0], atol=1e-6)
    coarse = maps.grid.coarse_index()
    human = learner.predict_human_std(states[coarse], mean[coarse])[:, 0]
    np.testing.assert_allclose(frame.human_std[::2, ::2].ravel(), human, atol=1e-6)
    rate = frame.policy_std + frame.human_std + learner.config.constant_rate
    np.testing.assert_allclose(frame.learning_rate, rate, atol=1e-6)
    z = learner.human_input(np.tile(maps.line_states, (maps.action_rows, 1)), np.repeat(maps.action_axes[0], 16))
    np.testing.assert_allclose(frame.state_action.ravel(), learner.human_models[0].predict(z)[1], atol=1e-6)
    maps.close()


def test_slice_pixels_round_trip():
    spec = ENVS["pendulum"]
    maps = LearnerMaps(gpc.make_learner("gpc", "pendulum"), spec, size=32)
    pixels = maps.grid.pixels(maps.grid.states)
    cols = np.tile(np.arange(32) + 0.5, 32)
    rows = np.repeat(np.arange(32) + 0.5, 32)
    np.testing.assert_allclose(pixels[:, 0], cols, atol=1e-9)
    np.testing.assert_allclose(pixels[:, 1], rows, atol=1e-9)


@pytest.mark.parametrize("content, message", [(None, "no such recording"), (b"hello", "not a Rerun recording")])
def test_bad_recordings_are_explained(tmp_path, content, message):
    from viz.inspect import RecordingError

    path = tmp_path / "x.rrd"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(RecordingError, match=message):
        summarize(path)


def test_truncated_recording_is_read_to_its_last_message_and_names_the_repair(tmp_path, pendulum):
    """Rerun 0.47 reads a file without its footer up to its last complete message; gpc says how to repair it."""
    path = pendulum[0]
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.warns(UserWarning, match="rerun rrd optimize"):
        summary = summarize(cut)
    rows = sum(e["rows"] for e in summary["entities"].values())
    assert 0 < rows < sum(e["rows"] for e in summarize(path)["entities"].values())
    run = subprocess.run([sys.executable, "-m", "gpc", "inspect", str(cut)], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0 and "Traceback" not in run.stderr
    assert run.stderr.strip().splitlines() == [
        f"gpc: warning: {cut}: the recording has no footer (its process did not close it); repair it with "
        f"`rerun rrd optimize {cut} -o {tmp_path / 'cut-repaired.rrd'}`"]


def _longest_run(flags):
    best = run = 0
    for flag in flags:
        run = run + 1 if flag else 0
        best = max(best, run)
    return best


def screenshots_of(path, out, views=None):
    """The headless viewer's pictures of a recording; skipped without a Vulkan driver, except in CI."""
    from viz.screenshots import ScreenshotError, capture

    if not Path("/usr/share/vulkan/icd.d").exists() and not shutil.which("vulkaninfo"):
        if os.environ.get("CI"):
            pytest.fail("CI must run the screenshot test: install mesa-vulkan-drivers (.ci/run does)")
        pytest.skip("no Vulkan driver (mesa-vulkan-drivers) for the headless viewer")
    try:
        return capture(path, out, views)
    except ScreenshotError as exc:
        if os.environ.get("CI"):
            raise
        pytest.skip(str(exc))


def test_the_headless_viewer_shows_every_tab_and_every_view_with_its_title(tmp_path):
    """Every page of every tab (both engines' maps; your controls, what you see, the slice) and every view, each
    named after what it shows, its title bar included, no text cut at the right edge, every map with its bar."""
    from PIL import Image

    from viz.screenshots import image_stats, view_file_name

    path, _, _ = record(tmp_path, "lunarlander", episodes=2, rate=0.3, max_steps=80, map_size=32,
                        keys_text="↑ / ↓: main engine")
    shots = screenshots_of(path, tmp_path / "shots")
    assert not (tmp_path / "shots" / ".xdg").exists()
    full = image_stats(shots["dashboard"])
    assert (full["width"], full["height"]) == (1600, 1000)
    pages = {name for name in shots if name.startswith("dashboard")}
    assert pages == {"dashboard", "dashboard-maps-lateral-engine", "dashboard-what-you-see", "dashboard-slice"}
    titles = view_names(path)
    assert len(titles) == 21  # 2 × (5 maps + events), 5 curves, environment, keys, explanation, slice
    assert {view_file_name(t) for t in titles} == set(shots) - pages
    for title in titles:
        pixels = np.asarray(Image.open(shots[view_file_name(title)]).convert("RGB")).astype(int)
        bar = pixels[4:24]
        # the title (or tab) bar: Rerun's dark bar with light text on it
        assert np.abs(np.median(bar.reshape(-1, 3), axis=0) - 13).max() <= 3, title
        assert (bar.max(axis=2) > 150).mean() > 0.005, title
        if title.startswith("feedback events"):  # a text log does not wrap: its lines must fit (documents wrap)
            assert not (pixels[30:, -16:].max(axis=2) > 120).any(), f"{title}: text reaches the right edge"
    maps = [view_file_name(t) for t in titles if t.startswith(("policy", "human model", "learning rate", "σ_h"))]
    assert len(maps) == 10, sorted(shots)  # five maps for each of the two engines
    # The darkest colour of each σ or rate scale: the bar beside the map (right of its centre) shows it.
    bottom = {"policy-uncertainty": (68, 1, 84), "human-model": (68, 1, 84), "sigma_h-s-a": (68, 1, 84),
              "learning-rate": (0, 0, 4)}
    for name in maps:
        pixels = np.asarray(Image.open(shots[name]).convert("RGB"), dtype=np.float64)
        height, width = pixels.shape[:2]
        middle = pixels[height // 4: 3 * height // 4, width // 4: 3 * width // 4]
        assert len(np.unique(middle.reshape(-1, 3), axis=0)) > 20, name  # the map is not one colour
        colour = next((c for key, c in bottom.items() if name.startswith(key)), None)
        if colour is not None:
            near = np.linalg.norm(pixels - np.array(colour), axis=2) < 30
            # a run of at least 8 pixels down one column: a bar's end, not the dictionary's dots
            runs = [c for c in range(width) if _longest_run(near[:, c]) >= 8]
            assert runs and max(runs) > width // 2, (name, runs[:5])


def test_an_exception_mid_session_still_leaves_a_valid_recording(tmp_path):
    class Failing(OracleTeacher):
        def advise(self, state, action):
            self.calls = getattr(self, "calls", 0) + 1
            if self.calls > 150:
                raise RuntimeError("the teacher fell over")
            return super().advise(state, action)

    env = gpc.make_env("pendulum", render_mode="rgb_array")
    learner = gpc.make_learner("gpc", env)
    teacher = Failing(REFERENCES["pendulum"], env.action_space.low, env.action_space.high, feedback_rate=0.3, seed=0)
    path = tmp_path / "failed.rrd"
    with pytest.raises(RuntimeError, match="fell over"):
        gpc.teach(env, learner, teacher, 3, seed=0, observers=[recording_to(path, learner)])
    verify = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    assert summarize(path)["feedback_events"] > 0


def test_a_killed_session_still_leaves_a_complete_recording(tmp_path):
    """SIGKILL gives the loop's process no chance to close anything; the dashboard worker closes the file."""
    import os
    import signal
    import time

    path = tmp_path / "killed.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "gpc", "teach", "lunarlander", "--episodes", "100", "--save",
                             str(path), "--viewer", "none", "--feedback-rate", "0.3"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and "episode   2/100" not in proc.stderr.readline():
        pass
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    from viz.inspect import verify_recording

    deadline = time.monotonic() + 60
    # The orphaned worker writes what reached it and the footer, then exits; `rrd verify` alone passes on a file
    # whose footer is still to come, so wait for the footer (a loaded machine takes seconds).
    while verify_recording(path) and time.monotonic() < deadline:
        time.sleep(0.5)
    verify = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    run = subprocess.run([sys.executable, "-m", "gpc", "inspect", str(path)], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0 and "no footer" not in run.stderr, run.stderr
    assert summarize(path)["feedback_events"] > 0  # what reached the worker is there


def test_without_the_alr_the_rate_map_shows_the_constant_rate():
    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("gpc", env, adaptive_rate=False, fixed_rate=0.4)
    maps = LearnerMaps(learner, ENVS["pendulum"], size=8)
    learner.correct(np.array([1.0, 0.0, 0.0]), np.array([0.0]), np.array([1]))
    frame = maps.frames(force_human=True)[0]
    np.testing.assert_allclose(frame.learning_rate, 0.4)
    assert learner.learning_rate_range() == (0.4, 0.4)


def test_an_env_without_a_preset_gets_a_slice_over_its_bounds():
    from gpc.envs import resolve

    spec = resolve("MountainCarContinuous-v0")
    assert spec.slice_range[0] == pytest.approx((-1.2, 0.6)) and spec.slice_range[1] == pytest.approx((-0.07, 0.07))
    maps = LearnerMaps(gpc.make_learner("gpc-ns", "MountainCarContinuous-v0"), spec, size=8)
    assert maps.grid.states[:, 0].min() == pytest.approx(-1.2) and maps.grid.states[:, 1].max() == pytest.approx(0.07)


@pytest.mark.parametrize("learner_name, overrides", [("gpc", {}), ("gpc-ns", {}), ("gpc", {"credit_delay": 3}),
                                                     ("coach", {})])
def test_the_worker_replica_equals_the_learner_after_a_session(tmp_path, learner_name, overrides):
    """GPC's copy is fed the by-products of each correction (no solve); COACH's repeats the corrections."""
    from viz.worker import BackgroundDashboard, DashboardOptions

    env = gpc.make_env("pendulum")
    learner = gpc.make_learner(learner_name, env, **overrides)
    teacher = OracleTeacher.for_env("pendulum", env, feedback_rate=0.3, seed=0)
    replica = tmp_path / "replica.npz"
    worker = BackgroundDashboard(ENVS["pendulum"], DashboardOptions(save=tmp_path / "s.rrd", replica_out=replica))
    history = gpc.teach(env, learner, teacher, 3, seed=0, observers=[worker])
    env.close()
    assert worker.worker_exitcode == 0
    copy = gpc.load_learner(replica)
    assert copy.corrections == learner.corrections == len(history.corrections) > 0
    if learner_name != "coach":
        assert not learner._feeds and all(not gp._grids for gp in learner.policies)  # recording stopped
        for mine, theirs in zip((*copy.policies, *copy.human_models), (*learner.policies, *learner.human_models),
                                strict=True):
            np.testing.assert_array_equal(mine.factor, theirs.factor)
            np.testing.assert_array_equal(mine.whitened_targets, theirs.whitened_targets)
    for s in np.random.default_rng(0).uniform(-1, 1, size=(50, 3)):
        np.testing.assert_array_equal(copy.act(s).action, learner.act(s).action)
    summary = summarize(tmp_path / "s.rrd")
    assert summary["corrections"] == len(history.corrections)


def test_recordings_follow_the_sessions_own_clock(tmp_path):
    """Frames every few steps and a map state after every 5th correction, however fast the session ran."""
    run = subprocess.run([sys.executable, "-m", "gpc", "teach", "pendulum", "--episodes", "3", "--feedback-rate",
                          "0.2", "--save", str(tmp_path / "d.rrd"), "--viewer", "none", "--quiet", "--json",
                          "--teacher-model", "lapse=0.1", "--set", "threshold=0.2"],
                         capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    result = __import__("json").loads(run.stdout)
    assert result["steps"] == 600 and result["recording"] == str(tmp_path / "d.rrd")
    import gpc

    session = {"env": "pendulum", "learner": "gpc", "preset": "tuned", "teacher": "oracle", "seed": 0,
               "feedback_rate": 0.2, "error_rate": 0.0, "delta": 0.05, "feedback_schedule": "constant",
               "active_learning": False, "teacher_model": ["Lapse(probability=0.1)"], "set": {"threshold": "0.2"},
               "gpc_version": gpc.__version__}
    assert {k: result.get(k) for k in session} == session  # what the session was, beside what it did
    summary = summarize(tmp_path / "d.rrd")
    assert {k: summary["session"].get(k) for k in session} == session  # and the recording says it a week later
    inspect = subprocess.run([sys.executable, "-m", "gpc", "inspect", str(tmp_path / "d.rrd")], capture_output=True,
                             text=True, timeout=60)
    assert ("session      pendulum · gpc (preset tuned) · set threshold=0.2 · oracle γ 0.2, e 0 with "
            "Lapse(probability=0.1) · seed 0") in inspect.stdout
    # every setting the learner ran with, whatever the presets say by then, and what made the recording
    assert "settings     policy_variance=0.001174," in inspect.stdout and "threshold=0.2," in inspect.stdout
    assert f"made with    gpc {gpc.__version__}" in inspect.stdout
    entities = summary["entities"]
    assert entities["/env/scene/rod"]["rows"] >= 600 // 10
    assert entities["/maps/policy/a0"]["rows"] >= result["corrections"] // 5 + 3


@pytest.mark.parametrize("learner_name", ["coach", "gpc"])
def test_a_blind_explanation_names_no_learner(learner_name):
    import types

    from gpc.loop import SessionInfo
    from viz.blueprint import explanation

    env = gpc.make_env("pendulum")
    learner = gpc.make_learner(learner_name, env)
    shown = types.SimpleNamespace(name="method A", has_gp_maps=learner.has_gp_maps, config=learner.config)
    text = explanation(ENVS["pendulum"], SessionInfo(env, shown, None, 1, 0), "person", blind=True)
    env.close()
    assert "method A" in text
    for word in ("COACH", "coach", "RBF", "GPC-NS", "with gpc", "|H|"):
        assert word not in text, word


def test_a_mixed_session_records_whose_corrections_they_were(tmp_path):
    from gpc.protocols import Feedback

    class Mixed(OracleTeacher):  # the oracle, with every third correction of its said to come from a person
        calls = 0

        def advise(self, state, action):
            feedback = super().advise(state, action)
            Mixed.calls += 1
            who = "person" if Mixed.calls % 3 == 0 else "oracle"
            return Feedback(feedback.h, tuple(who if v else "" for v in feedback.h))

    env = gpc.make_env("pendulum", render_mode="rgb_array")
    learner = gpc.make_learner("gpc", env)
    teacher = Mixed(REFERENCES["pendulum"], env.action_space.low, env.action_space.high, feedback_rate=0.5, seed=0)
    path = tmp_path / "mixed.rrd"
    history = gpc.teach(env, learner, teacher, 3, seed=0, observers=[recording_to(path, learner)])
    env.close()
    entities = summarize(path)["entities"]
    assert entities["/curves/corrections_by/person"]["rows"] >= 2 and "/curves/corrections_by/oracle" in entities
    person = sum(src == "person" for c in history.corrections for src in c.sources)
    _, values = read_scalars(path, "curves/corrections_by/person")
    assert 0 < values.sum() <= person


def test_sigterm_to_screenshot_leaves_no_viewer_behind(tmp_path):
    import contextlib
    import shutil
    import signal
    import time

    if not Path("/usr/share/vulkan/icd.d").exists() and not shutil.which("vulkaninfo"):
        pytest.skip("no Vulkan driver (mesa-vulkan-drivers) for the headless viewer")
    path, _, _ = record(tmp_path, episodes=1, rate=0.3)

    def below(pid: int) -> set[str]:
        """The processes under ``pid`` (the viewer runs under rerun's Python wrapper)."""
        found, frontier = set(), {str(pid)}
        while frontier:
            children = set()
            for p in frontier:
                for task in Path(f"/proc/{p}/task").glob("*/children"):
                    with contextlib.suppress(OSError):
                        children |= set(task.read_text().split())
            frontier = children - found
            found |= children
        return found

    def viewers(parent: int | None = None) -> set[str]:
        """Headless viewers running (under ``parent`` only: other tests may run theirs at the same time)."""
        found = subprocess.run(["pgrep", "-f", "rerun_cli/rerun --headless"], capture_output=True, text=True)
        return set(found.stdout.split()) & (below(parent) if parent else set(found.stdout.split()))

    proc = subprocess.Popen([sys.executable, "-m", "gpc", "screenshot", str(path), "--out", str(tmp_path / "s")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    started = set()
    while time.monotonic() < deadline and not started:
        time.sleep(0.2)
        started = viewers(proc.pid)
    assert started, "the headless viewer did not start"
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 2 and "Traceback" not in err, err
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and started & viewers():
        time.sleep(0.2)
    assert not started & viewers(), "the headless viewer was left running"


def test_the_active_learning_cue_shows_when_the_learner_asks(tmp_path):
    import dataclasses

    from gpc.loop import SessionInfo, StepEvent

    env = gpc.make_env("pendulum", render_mode="rgb_array")
    learner = gpc.make_learner("gpc", env)
    path = tmp_path / "cue.rrd"
    dashboard = recording_to(path, learner, cue_threshold=0.5)
    dashboard.on_session_start(SessionInfo(env, learner, None, 1, 0))
    state, _ = env.reset(seed=0)
    dashboard.on_episode_start(0, state)
    action = learner.act(state)
    asks = [0.9, 0.95, 0.2, 0.1, 0.7]  # on, (still on), off, (still off), on
    for t, q in enumerate(asks):
        event = StepEvent(0, t, t, state, dataclasses.replace(action, query_probability=np.array([q])),
                          np.zeros(1, dtype=int), None, 0.0, state, t == len(asks) - 1)
        dashboard.on_step(event)
    dashboard.close()
    env.close()
    assert summarize(path)["entities"]["/env/cue"]["rows"] == 3


@pytest.mark.parametrize("budget, recentred", [(None, 2), (1e-9, 1)])
def test_live_sessions_recentre_the_slice_within_a_time_budget(tmp_path, budget, recentred):
    """Without a budget the slice follows every episode; with one, a re-centring waits until it fits."""
    path, history, _ = record(tmp_path, "lunarlander", episodes=3, rate=0.5, max_steps=40, map_size=8,
                              recentre_budget=budget)
    assert all(e.corrections.sum() > 0 for e in history.episodes[:2])
    rows = summarize(path)["entities"]["/maps/slice"]["rows"]
    assert rows == 1 + recentred  # the first slice, and one per re-centring


def test_a_recording_of_rerun_041_opens_in_gpc_screenshot(tmp_path):
    """The 0.41 fixture, migrated on the fly: every view, and the Pendulum drawn from its observations (the red
    rod on white, the pivot in black)."""
    from PIL import Image

    if not Path("/usr/share/vulkan/icd.d").exists() and not shutil.which("vulkaninfo"):
        pytest.skip("no Vulkan driver (mesa-vulkan-drivers) for the headless viewer")
    run = subprocess.run([sys.executable, "-m", "gpc", "screenshot", str(FIXTURE), "--out", str(tmp_path / "s")],
                         capture_output=True, text=True, timeout=300)
    if run.returncode != 0 and "Vulkan" in run.stderr and not os.environ.get("CI"):
        pytest.skip(run.stderr.strip().splitlines()[-1])
    assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr
    assert "made with Rerun 0.41.0, read with" in run.stderr and "migrated copy" in run.stderr
    saved = dict(line.split(": ", 1) for line in run.stdout.splitlines())
    assert len([n for n in saved if not n.startswith("dashboard")]) == 13 + 5  # its views, and the short names
    pixels = np.asarray(Image.open(saved["environment"]).convert("RGB"), dtype=np.float64)
    share = {name: float(np.mean(np.linalg.norm(pixels - np.array(colour), axis=2) < 40))
             for name, colour in (("white", (255, 255, 255)), ("rod", (204, 77, 77)), ("pivot", (0, 0, 0)))}
    assert share["white"] > 0.5 and share["rod"] > 0.01 and share["pivot"] > 0.0005, share
    assert FIXTURE.read_bytes()[4:8] == bytes([0, 41, 0, 0])  # the fixture itself is left as it was


@pytest.mark.parametrize("env_name, variant, overrides", [
    ("pendulum", "paper", {}), ("pendulum", "paper", {"max_human_points": 25}), ("pendulum", "tuned", {}),
    ("lunarlander", "tuned", {})])
def test_the_human_map_recomputed_where_it_changed_equals_a_full_recomputation(env_name, variant, overrides):
    """σ_h(s, P(s)) is kept current by the human model's tracked grid and re-solved only where P(s) moved; it
    must still be the map a full recomputation gives, to well within a colour step (appends, and with a small
    budget replacements, on one or two actions), solving only a share of the points."""
    env = gpc.make_env(env_name)
    learner = gpc.make_learner("gpc", env, variant=variant, **overrides)
    maps = LearnerMaps(learner, ENVS[env_name], size=16)

    class Refresh(gpc.Observer):
        def on_step(self, event):
            if event.update is not None:
                maps.frames(force_human=True)

    gpc.teach(env, learner, OracleTeacher.for_env(env_name, env, feedback_rate=0.4, seed=3), 3, seed=3,
              observers=[Refresh()], max_steps=120)
    env.close()
    share = maps.human_points_solved / (maps._human_refreshes * 64 * maps.k)
    # Table II's Pendulum policy moves P(s) only near each correction; the tuned ones (wide kernels) move it over
    # much of the map early in a session, and those points must be solved again.
    assert maps._human_refreshes > 30 and share < (0.3 if variant == "paper" else 0.6), share
    coarse = maps.grid.states[maps._coarse]
    for j, gp in enumerate(learner.human_models):
        z = np.column_stack([coarse, maps._human_actions[j]])
        exact = gp.predict(z)[1]
        print(env_name, overrides, "largest difference / prior σ:",
              float(np.abs(maps._human_coarse[j] - exact).max() / gp.kernel.prior_std))
        # within a quarter of the map's colour step (1/256 of [0, prior σ])
        np.testing.assert_allclose(maps._human_coarse[j], exact, atol=gp.kernel.prior_std / 1024)


def test_the_worker_logs_what_the_dashboard_logs_in_process(tmp_path):
    """Quiet steps reach the worker's dashboard as arrays; the recording has the rows of the per-step path."""
    from viz.worker import BackgroundDashboard, DashboardOptions

    counts = []
    for name in ("worker", "inline"):
        env = gpc.make_env("pendulum")
        learner = gpc.make_learner("gpc", env)
        teacher = OracleTeacher.for_env("pendulum", env, feedback_rate=0.2, seed=5)
        path = tmp_path / f"{name}.rrd"
        observer = (BackgroundDashboard(ENVS["pendulum"], DashboardOptions(save=path, frame_every=6, map_size=16))
                    if name == "worker" else recording_to(path, learner, frame_every=6, map_size=16))
        observers = [observer]
        if name == "inline":
            from viz.replaylog import ReplayLog

            observers.append(ReplayLog(observer.rec, ENVS["pendulum"]))
        gpc.teach(env, learner, teacher, 3, seed=5, observers=observers)
        env.close()
        counts.append({e: i["rows"] for e, i in summarize(path)["entities"].items()})
    worker, inline = counts
    assert worker == inline
    assert worker["/env/scene/rod"] == 600 // 6 + 1 and worker["/curves/query_probability"] == 600 + 1


def test_a_session_goes_on_when_the_dashboard_worker_dies(tmp_path):
    """The loop never waits for the worker and never fails with it: a killed worker's pipe is dropped."""
    import signal
    import time

    from viz.worker import BackgroundDashboard, DashboardOptions

    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("gpc", env)
    dashboard = BackgroundDashboard(ENVS["pendulum"], DashboardOptions(save=tmp_path / "d.rrd"))

    class KillAfterFirstEpisode(gpc.Observer):
        def on_episode_end(self, record):
            if record.episode == 0:
                os.kill(dashboard._process.pid, signal.SIGKILL)
                dashboard._process.join(10)

    started = time.monotonic()
    history = gpc.teach(env, learner, OracleTeacher.for_env("pendulum", env, feedback_rate=0.2, seed=0), 4, seed=0,
                        observers=[dashboard, KillAfterFirstEpisode()])
    env.close()
    assert len(history.episodes) == 4 and time.monotonic() - started < 60
    assert dashboard._outbox.broken and dashboard.worker_exitcode == -signal.SIGKILL


def test_the_worker_outlives_a_sigterm_to_the_group_and_one_given_up_on_is_killed(tmp_path):
    """SIGTERM reaches the whole process group (`timeout`, `kill -- -PGID`): the worker ignores it (the session's
    handler never runs there) and goes on writing; a session that gives up waiting kills it (else the loop's
    process waited for it at exit forever, as when a viewer died before taking the stream)."""
    import signal

    from viz.worker import BackgroundDashboard, DashboardOptions

    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("gpc", env)
    dashboard = BackgroundDashboard(ENVS["pendulum"], DashboardOptions(save=tmp_path / "d.rrd"), close_timeout=0.0)
    caught = []
    previous = signal.signal(signal.SIGTERM, lambda *args: caught.append(args))  # as gpc teach's StopFlag does
    try:
        dashboard.on_session_start(gpc.loop.SessionInfo(env, learner, None, 1, 0))
        dashboard._process.terminate()
        dashboard._process.join(1.0)
        assert dashboard._process.is_alive()
        dashboard.close()  # no time to wait: given up on at once
        assert not dashboard._process.is_alive() and dashboard.worker_exitcode in (0, -signal.SIGKILL)
    finally:
        signal.signal(signal.SIGTERM, previous)
        if dashboard._process.is_alive():
            dashboard._process.kill()
        env.close()
    assert not caught  # the signal went to the worker, not to this process


def test_closing_never_waits_long_for_a_viewer_that_went_away(tmp_path, monkeypatch, capsys):
    """A viewer that died before it took the stream held an unbounded flush (and the session's end) forever."""
    import socket
    import time

    import viz.dashboard

    monkeypatch.setattr(viz.dashboard, "FLUSH_SECONDS", 1.0)
    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("gpc", env)
    blueprint = make_blueprint(ENVS["pendulum"], 1, is_gp=True, scene_size=(250.0, 250.0))
    sinks = Sinks(save=tmp_path / "gone.rrd", viewer="serve", grpc_url=f"rerun+http://127.0.0.1:{port}/proxy")
    dashboard = RerunDashboard(ENVS["pendulum"], open_stream(sinks, blueprint))
    teacher = OracleTeacher.for_env("pendulum", env, feedback_rate=0.3, seed=0)
    started = time.monotonic()
    gpc.teach(env, learner, teacher, 1, seed=0, observers=[dashboard], max_steps=50)
    env.close()
    assert time.monotonic() - started < 30
    assert "did not reach every sink" in capsys.readouterr().err
    assert summarize(tmp_path / "gone.rrd")["episodes"] == 1  # the file is whole


def test_the_path_never_jumps_across_the_map(pendulum):
    """Pendulum's θ wraps from π to −π: the episode's path is cut there instead of drawn across the map."""
    path, _, _ = pendulum
    _, strips = read_component(path, "maps/trajectory", "LineStrips2D:strips")
    assert strips and sum(len(row) for row in strips) > len(strips)  # the wraps did cut some paths
    size = 64
    for row in strips:
        for strip in row:
            points = np.asarray(strip)
            assert len(points) >= 2
            assert np.abs(np.diff(points, axis=0)).max() <= size / 2


def test_maps_that_would_look_one_colour_are_drawn_on_the_range_they_hold(lunar):
    """Every σ and rate map spans at least half its colour bar (or holds a single value), and its bar's labels
    at that step give the range it was drawn on."""
    path, _, learner = lunar
    narrowed = 0
    for kind in ("policy_uncertainty", "human_uncertainty", "learning_rate", "human_state_action"):
        for j in range(2):
            steps, images = depth_images(path, f"maps/{kind}/a{j}")
            # Logged when they change: a map state's labels are the last ones at or before its step.
            labels = labelled_points(path, f"maps/scales/{kind}/a{j}/labels")
            assert len(steps) >= 3 and labels[0][0] == 0 and len(labels) <= len(steps)
            full = {"learning_rate": learner.learning_rate_range()}.get(kind, (0.0, None))
            for step, image in zip(steps, images, strict=True):
                shown = image.astype(np.float64)
                current = [row for at, row in labels if at <= step][-1]
                values = [float(text) for _, _, text in current if text != "cube-root scale"]
                low, high = min(values), max(values)
                spread = (high - low) * (1 - shown.min()) ** 3  # the values' spread, from the stretched image
                flat = spread <= 1e-3 * (full[1] if full[1] is not None else high)
                assert shown.max() - shown.min() >= 0.5 - 1e-3 or flat, (kind, j, step, low, high)
                narrowed += low > full[0] + 1e-9
    assert narrowed > 0  # the short session does have maps that would have looked flat


def test_colour_bars_say_they_are_stretched_and_label_their_values_where_the_stretch_puts_them(pendulum):
    path, _, learner = pendulum
    [(_, policy)] = labelled_points(path, "maps/scales/policy/a0/labels", static=True)
    assert [text for *_, text in policy] == ["-2", "0", "2"]  # the action's bounds, linear
    steps, rows = zip(*labelled_points(path, "maps/scales/human_uncertainty/a0/labels"), strict=True)
    size = 64
    for row in rows:
        texts = [text for *_, text in row]
        assert texts[-1] == "cube-root scale" and len(texts) == 5
        values = [float(t) for t in texts[:-1]]
        scale = scale_for("human_uncertainty", values[0], values[-1])
        for (_, y, _), value in zip(row[:-1], values, strict=True):
            position = float(scale.display(np.array([value]))[0])
            assert y == pytest.approx((1 - position) * (size - 1) + 0.5, abs=0.05 * size)
        # evenly spaced values at unevenly spaced heights: the middle label sits 7/8 of the way up in value
        assert values[2] == pytest.approx(values[0] + 0.875 * (values[-1] - values[0]), rel=0.02)


def test_sigma_h_of_s_and_a_says_where_it_holds_the_other_slice_coordinate(pendulum, lunar):
    path, _, _ = pendulum
    assert "σ_h(s, a) at dθ/dt = 0 · torque" in view_names(path)
    [(_, held)] = labelled_points(path, "maps/human_state_action/a0/held", static=True)
    assert [text for *_, text in held] == ["at angular velocity dθ/dt = 0"]
    path, history, _ = lunar
    assert {"σ_h(s, a) at the slice's y · main engine", "σ_h(s, a) at the slice's y · lateral engine"} <= \
        view_names(path)
    rows = labelled_points(path, "maps/human_state_action/a0/held")
    slices = summarize(path)["entities"]["/maps/slice"]["rows"]
    assert len(rows) == slices >= 2  # the first slice and one per re-centring
    assert rows[0][0] == 0  # shown from the session's first step
    _, texts = read_component(path, "maps/slice", "TextDocument:text")
    for (_, [(_, _, text)]), document in zip(rows, texts, strict=True):
        value = text.removeprefix("at y position = ")
        assert f"σ_h(s, a) also holds y position = {float(value):.2f}" in document[0]


def test_an_env_without_a_preset_names_its_axes_as_gymnasium_documents_them(tmp_path):
    """Gymnasium's spaces carry no names; its environments' documentation does (MountainCar: position, velocity)."""
    from gpc.envs import resolve

    spec = resolve("MountainCarContinuous-v0")
    assert spec.view_labels == ("position of the car along the x-axis", "velocity of the car")
    assert spec.action_labels == ()  # its action is described in prose: the dashboard calls it "action"
    env = gpc.make_env(spec)
    learner = gpc.make_learner("gpc-ns", env)
    # An oracle that pushes the way the car moves, as a person rocks it up the hill
    teacher = OracleTeacher(lambda s: np.array([1.0 if s[1] >= 0 else -1.0]), env.action_space.low,
                            env.action_space.high, feedback_rate=0.5, seed=0)
    path = tmp_path / "mountaincar.rrd"
    blueprint = make_blueprint(spec, 1, is_gp=True, map_size=16)
    dashboard = RerunDashboard(spec, open_stream(Sinks(save=path), blueprint), map_size=16)
    gpc.teach(env, learner, teacher, 1, seed=0, observers=[dashboard], max_steps=40)
    env.close()
    [(_, axes)] = labelled_points(path, "maps/axes", static=True)
    texts = [text for *_, text in axes]
    assert "→ position" in texts and "↑ velocity" in texts  # long names shortened; "what you see" has them whole
    _, about = read_component(path, "about", "TextDocument:text", static=True)
    assert "position of the car along the x-axis" in about[0][0] and "velocity of the car" in about[0][0]
    names = view_names(path)
    assert {"policy P(s) · action", "σ_h(s, a) at velocity = 0 · action", "feedback events · action"} <= names
    assert not any("a0" in name or "state 0" in name for name in names)


def test_the_curves_are_wide_and_carry_a_legend_only_where_there_are_series_to_tell_apart(pendulum, lunar):
    """Rerun labels the step axis at powers of ten far enough apart: the curves span the window, two then three
    a row, under the maps (not beside the environment); a legend only with several series (Lunar Lander's two
    engines), none for Pendulum's single action."""
    import uuid

    for path, legends in ((pendulum[0], set()), (lunar[0], {"corrections", "r / r_max", "query prob."})):
        blueprint = read_blueprint(path)
        root = f"/container/{uuid.UUID(bytes=bytes(blueprint['/viewport']['ViewportBlueprint:root_container']))}"
        kinds = {1: "Tabs", 2: "Horizontal", 3: "Vertical", 4: "Grid"}
        children = blueprint[root]["ContainerBlueprint:contents"]
        assert kinds[blueprint[root]["ContainerBlueprint:container_kind"]] == "Vertical" and len(children) == 2
        rows = blueprint["/" + children[1]]["ContainerBlueprint:contents"]
        titles = [[blueprint["/" + view]["ViewBlueprint:display_name"]
                   for view in blueprint["/" + row]["ContainerBlueprint:contents"]] for row in rows]
        assert titles == [["return", "corrections"], ["r / r_max", "dictionary", "query prob."]]
        shown = {blueprint[f"/{view}"]["ViewBlueprint:display_name"] for row in rows
                 for view in blueprint["/" + row]["ContainerBlueprint:contents"]
                 if blueprint.get(f"/{view}/PlotLegend", {}).get("PlotLegend:visible")}
        assert shown == legends


def _mapped_factors(pid) -> int:
    """How many shared factor blocks (``gpc.gp.SharedFactor``) process ``pid`` maps."""
    return Path(f"/proc/{pid}/maps").read_text().count("memfd:gpc-factor")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="memfd and /proc are Linux's")
@pytest.mark.parametrize("learner_name", ["gpc", "gpc-ns"])
def test_a_live_worker_follows_the_learners_factors_where_they_are(tmp_path, learner_name):
    """In a paced session the worker keeps no factors of its own: it maps the learner's, and its copy still
    equals the learner at the end; the session learns what it learns without the dashboard, bit for bit."""
    from viz.worker import SHARES_FACTORS, BackgroundDashboard, DashboardOptions

    if not SHARES_FACTORS:
        pytest.skip("factors are shared on x86-64 only")

    def session(observers):
        env = gpc.make_env("pendulum")
        learner = gpc.make_learner(learner_name, env, rebuild_tolerance=0.0)  # GPC-NS: a new kernel every time
        teacher = OracleTeacher.for_env("pendulum", env, feedback_rate=0.3, seed=0)
        history = gpc.teach(env, learner, teacher, 2, seed=0, observers=observers, fps=400)
        env.close()
        return history, learner

    replica, stats = tmp_path / "replica.npz", tmp_path / "stats.json"
    seen = []

    class Probe(gpc.Observer):
        def on_step(self, event):
            if event.step == 100:
                seen.append((_mapped_factors(os.getpid()), _mapped_factors(self.worker._process.pid)))

    worker = BackgroundDashboard(ENVS["pendulum"], DashboardOptions(save=tmp_path / "s.rrd", replica_out=replica,
                                                                    stats_out=stats, live=True))
    probe = Probe()
    probe.worker = worker
    history, learner = session([worker, probe])
    plain, alone = session([])
    assert worker.shared and worker.worker_exitcode == 0
    assert seen == [(2, 2)]  # a policy and a human model, mapped by both processes
    assert __import__("json").loads(stats.read_text())["shared"]
    np.testing.assert_array_equal(history.returns, plain.returns)
    copy = gpc.load_learner(replica)
    assert copy.corrections == learner.corrections == len(history.corrections) > 0
    for mine, theirs, other in zip((*copy.policies, *copy.human_models), (*learner.policies, *learner.human_models),
                                   (*alone.policies, *alone.human_models), strict=True):
        np.testing.assert_array_equal(mine.factor, theirs.factor)
        np.testing.assert_array_equal(mine.whitened_targets, theirs.whitened_targets)
        np.testing.assert_array_equal(mine.inputs, theirs.inputs)
        np.testing.assert_array_equal(theirs.factor, other.factor)
    for s in np.random.default_rng(0).uniform(-1, 1, size=(20, 3)):
        np.testing.assert_array_equal(copy.act(s).action, learner.act(s).action)
    summary = summarize(tmp_path / "s.rrd")
    assert summary["corrections"] == len(history.corrections) and summary["entities"]["/maps/policy/a0"]["rows"] >= 2
    del learner, copy, worker, probe, mine, theirs  # (the worker's Process object keeps its arguments)
    __import__("gc").collect()
    assert _mapped_factors(os.getpid()) == 0  # the block goes with the last learner that holds it


def test_maps_over_their_memory_budget_thin_out_and_stay_exact():
    """Under a memory budget the grids are tracked on every other point (drawn as 2 x 2 blocks), thinned again
    as the dictionaries grow; at the points tracked the maps are the learner's, as at full size."""
    env = gpc.make_env("lunarlander")
    learner = gpc.make_learner("gpc", env)
    full = LearnerMaps(learner, ENVS["lunarlander"], size=16)
    maps = LearnerMaps(learner, ENVS["lunarlander"], size=16, memory=200_000)
    assert maps.stride == 1  # an empty learner's maps fit at full size
    teacher = OracleTeacher.for_env("lunarlander", env, feedback_rate=0.5, seed=2)
    strides = []

    class Draw(gpc.Observer):
        def on_step(self, event):
            if event.update is not None:
                maps.frames(force_human=True)
                strides.append(maps.stride)

    gpc.teach(env, learner, teacher, 3, seed=2, observers=[Draw()], max_steps=100)
    env.close()
    assert strides[0] == 1 and strides[-1] >= 2 and maps.nbytes <= 200_000 < full._bytes(1)
    frames, exact = maps.frames(force_human=True), full.frames(force_human=True)
    s = maps.stride
    mean, std = learner.predict_policy(maps.grid.states)
    for j in range(2):
        np.testing.assert_allclose(frames[j].policy[::s, ::s].ravel(), mean[maps._fine, j], atol=1e-5)
        np.testing.assert_allclose(frames[j].policy_std[::s, ::s].ravel(), std[maps._fine, j], atol=1e-6)
        # each value fills its block, and the blocks are the full maps' values at their corners
        np.testing.assert_array_equal(frames[j].policy, np.repeat(np.repeat(frames[j].policy[::s, ::s], s, 0), s, 1))
        np.testing.assert_allclose(frames[j].policy[::s, ::s], exact[j].policy[::s, ::s], atol=1e-5)
        np.testing.assert_allclose(frames[j].state_action[::s, ::s], exact[j].state_action[::s, ::s], atol=1e-5)
        z = np.column_stack([maps.grid.states[maps._coarse], maps._human_actions[j]])  # σ_h where it was last moved
        np.testing.assert_allclose(maps._human_coarse[j], learner.human_models[j].predict(z)[1], atol=1e-5)
    maps.close()
    full.close()
