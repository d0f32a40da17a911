"""The app's logic without a subprocess: typed options, the teacher registry, the task table and what a person
reads (the first line, the summary, `gpc envs`, `gpc evaluate`), each in this process."""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import re
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

import gpc
from gpc.app.cli import build_parser, main
from gpc.app.common import CLIError
from gpc.app.options import OptionGroup, OrNone, TeacherOptions, option, read_table
from gpc.app.registry import (
    TEACHERS,
    Teaching,
    credit_overrides,
    credit_seconds,
    describe_teacher,
    person_kind,
    session_clock,
    session_pace,
)
from gpc.app.teach import TeachOptions
from gpc.envs import ENVS, TASKS
from gpc.loop import EpisodeRecord, History, SessionInfo
from gpc.settings import Integer

ROOT = Path(__file__).resolve().parents[1]


def teach_options(*argv: str) -> TeachOptions:
    return TeachOptions.from_args(build_parser().parse_args(["teach", "pendulum", *argv]))


@pytest.fixture
def pendulum():
    env = gpc.make_env("pendulum")
    yield env
    env.close()


# ------------------------------------------------------------------------------------------ typed options
def test_a_command_line_becomes_typed_groups_with_their_defaults():
    o = teach_options("--set", "threshold=0.2", "--set", "constant_rate=0.1", "--teacher-model", "lapse=0.1")
    assert (o.session.env, o.session.episodes, o.session.seed, o.session.fps) == ("pendulum", 10, 0, None)
    assert o.learner.settings == (("threshold", "0.2"), ("constant_rate", "0.1"))  # a repeatable flag: a tuple
    assert o.teacher.teacher == "oracle" and len(o.teacher.teacher_model) == 1
    assert (o.view.map_size, o.output.checkpoint_seconds, o.output.no_record) == (64, 60.0, False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.session.episodes = 3  # nothing below the command writes back into its options


@pytest.mark.parametrize("argv, message", [
    (["--episodes", "0"], "--episodes must be at least 1 to teach, got 0"),
    (["--map-size", "2"], "--map-size must be from 4 to 512 grid points per side, got 2"),
    (["--map-every", "0"], "--map-every must be at least 1, got 0"),
    (["--frame-hz", "-1"], "--frame-hz must be a number ≥ 0 (0: every frame), got -1.0"),
    (["--fps", "0"], "--fps must be a positive number of steps per second, got 0.0"),
    (["--max-steps", "0"], "--max-steps caps every episode at that many steps and must be at least 1, got 0"),
    (["--checkpoint-seconds", "0"], "--checkpoint-seconds must be a number > 0 (inf: at episode ends only)"),
    (["--correction-hz", "0"], "--correction-hz must be a positive number, got 0.0"),
    (["--save", "x.rrd", "--no-record"], "--save x.rrd and --no-record contradict each other"),
    (["--teacher", "terminal", "--teacher-model", "lapse=0.1"], "--teacher-model simulates a person's errors"),
    (["--teacher", "keyboard", "--pad-map", "p.toml", "--pad", "8bitdo"], "--pad-map and --pad are for a gamepad, "
                                                                          "and --teacher keyboard has none"),
    (["--teacher", "mixed", "--pad", "8bitdo"], "--pad is for a gamepad, and --teacher mixed has none: use "
                                                "--teacher gamepad (or --teacher mixed --person gamepad)"),
    (["--teacher", "mixed", "--person", "gamepad", "--keys", "k.toml"], "--keys k.toml is a keyboard's map, and a "
                                                                        "gamepad teaches here"),
    (["--person", "gamepad"], "--person chooses who overrides the oracle with --teacher mixed; --teacher oracle has "
                              "no one to override"),
])
def test_each_constraint_is_one_line_naming_the_flag(argv, message):
    with pytest.raises(CLIError) as exc:
        teach_options(*argv)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_checkpoints_at_episode_ends_only_are_inf_seconds():
    assert teach_options("--checkpoint-seconds", "inf").output.checkpoint_seconds == float("inf")


def test_a_new_option_is_one_field():
    @dataclasses.dataclass(frozen=True)
    class Budget(OptionGroup):
        title: ClassVar[str] = "budget"
        total_steps: int | None = option(None, "end the session after this many steps", type=int,
                                         constraint=OrNone(Integer(1)))

    parser = argparse.ArgumentParser()
    Budget.add_to(parser)
    assert Budget.from_args(parser.parse_args(["--total-steps", "300"])).total_steps == 300
    assert Budget.from_args(parser.parse_args([])).total_steps is None
    assert "--total-steps" in parser.format_help() and "budget:" in parser.format_help()
    with pytest.raises(CLIError, match="--total-steps must be a whole number ≥ 1, got 0"):
        Budget.from_args(parser.parse_args(["--total-steps", "0"]))


def test_a_table_is_read_by_the_same_constraints():
    @dataclasses.dataclass(frozen=True)
    class Table:
        runs: int = gpc.settings.setting(2, Integer(1), "runs")

    assert read_table(Table, {"runs": 3}, "[t]") == {"runs": 3}
    with pytest.raises(ValueError, match=r"\[t\] runs must be a whole number ≥ 1, got 0"):
        read_table(Table, {"runs": 0}, "[t]")
    with pytest.raises(ValueError, match=r"\[t\]: unknown key\(s\) walks \(known: runs\)"):
        read_table(Table, {"walks": 1}, "[t]")


def test_no_command_below_its_function_reads_a_namespace():
    app = ROOT / "gpc" / "app"
    found = [f"{p.relative_to(ROOT)}:{n}" for p in app.rglob("*.py")
             for n, line in enumerate(p.read_text().splitlines(), 1) if "getattr(args" in line]
    assert not found


# ------------------------------------------------------------------------------------------ the teacher registry
def test_every_kind_of_teacher_is_one_entry_with_its_facts():
    assert list(TEACHERS) == ["oracle", "keyboard", "terminal", "gamepad", "mixed"]
    facts = {name: (k.person, k.oracle, k.paced, k.credit, k.keys) for name, k in TEACHERS.items()}
    assert facts == {"oracle": (False, True, False, False, ""), "keyboard": (True, False, True, True, "display"),
                     "terminal": (True, False, True, True, "terminal"), "gamepad": (True, False, True, True, "pad"),
                     "mixed": (True, True, True, True, "person")}
    # The oracle with a person: the person's keys are those of --person, the keyboard unless it says otherwise.
    assert [person_kind(TeacherOptions(teacher="mixed", person=p)).name for p in (None, "terminal", "gamepad")] == \
        ["keyboard", "terminal", "gamepad"]
    # A person in the terminal is a person on the dashboard, not the oracle.
    assert TEACHERS["terminal"].label == "person" and TEACHERS["oracle"].label == "simulated teacher (oracle)"
    parser = build_parser()
    teach = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices["teach"]
    assert next(a for a in teach._actions if a.dest == "teacher").choices == tuple(TEACHERS)


def test_one_pace_per_task_for_a_person_in_teach_and_study(pendulum):
    from gpc.app.study.protocol import Protocol

    assert session_pace("oracle", None, "pendulum", pendulum) is None  # the oracle alone: unpaced
    assert session_clock("oracle", None, "pendulum", pendulum) == 30.0  # ... on the env's own clock
    protocol = Protocol(name="t")
    for name in TASKS:
        env = gpc.make_env(name)
        for kind in ("keyboard", "terminal", "gamepad", "mixed"):
            assert session_pace(kind, None, name, env) == protocol.pace(name) == TASKS[name].person_pace
        env.close()
    assert session_pace("mixed", None, "cartpole", pendulum) == 12.0  # not Cart-Pole's 50 frames per second
    assert session_pace("keyboard", 7.0, "pendulum", pendulum) == 7.0  # --fps wins
    assert session_pace("keyboard", None, "MountainCarContinuous-v0", pendulum) == 30.0  # elsewhere: its frame rate


def test_credit_follows_the_kind_and_its_delay(pendulum):
    """A person's learner estimates the delay; a learner that cannot assumes 0.3 s; a teacher model's delay is
    never what the learner is told."""
    from gpc.agent import GPCConfig
    from gpc.coach import CoachConfig

    assert credit_seconds(TeacherOptions()) is None and credit_overrides(TeacherOptions(), GPCConfig, 30) == {}
    assert credit_seconds(TeacherOptions(teacher="keyboard")) == "auto"
    person = TeacherOptions(teacher="mixed")
    clock = session_clock("mixed", None, "pendulum", pendulum)
    # estimated up to 1.5 s at 20 steps/s, 0.3 s assumed until the estimate rests on a few episodes
    assert credit_overrides(person, GPCConfig, clock) == {"credit_auto": True, "credit_max_delay": 30,
                                                          "credit_delay": 6}
    assert credit_overrides(person, CoachConfig, clock) == {"credit_delay": 6, "credit_assignment": 1}  # 0.3 s
    assert credit_seconds(TeacherOptions(teacher="keyboard", credit="off")) is None
    modelled = TeacherOptions(teacher_model=tuple(gpc.app.options.parse_teacher_model("delay=0.4")), credit="on")
    assert credit_seconds(modelled) == "auto"
    told = TeacherOptions(teacher_model=modelled.teacher_model, credit_delay=0.4)
    assert credit_seconds(told) == 0.4 and credit_overrides(told, GPCConfig, 50) == {"credit_delay": 20}


def test_a_keyboard_without_a_display_falls_back_to_the_terminal_and_says_so(monkeypatch):
    import gpc.app.registry as registry

    monkeypatch.setattr(registry, "has_display", lambda: False)
    monkeypatch.setattr(registry, "terminal_is_there", lambda: True)
    keyboard = Teaching.choose(TeacherOptions(teacher="keyboard"))
    assert keyboard.terminal and keyboard.fallback and keyboard.session() == {"teacher": "keyboard",
                                                                             "keys": "terminal"}
    assert describe_teacher(keyboard.session()) == "keyboard (keys from this terminal: no X display)"
    mixed = Teaching.choose(TeacherOptions(teacher="mixed"))
    assert mixed.fallback and describe_teacher(mixed.session()).startswith(
        "mixed (keys from this terminal: no X display) γ 0.05, e 0")
    assert not Teaching.choose(TeacherOptions(teacher="terminal")).fallback  # asked for: no fallback
    monkeypatch.setattr(registry, "terminal_is_there", lambda: False)
    assert not Teaching.choose(TeacherOptions(teacher="keyboard")).terminal  # no terminal either: pynput says why


def test_the_first_line_says_how_the_teacher_behaves_as_inspect_does(capsys, tmp_path, monkeypatch):
    from gpc.app.recordings import describe_session

    monkeypatch.chdir(tmp_path)
    argv = ["teach", "pendulum", "--episodes", "1", "--max-steps", "3", "--no-record", "--viewer", "none",
            "--feedback-schedule", "exp:0.1", "--delta", "0.1", "--active-learning", "--teacher-model", "delay=0.3",
            "--credit-delay", "0.3", "--json"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    first = next(line for line in captured.err.splitlines() if line.startswith("teaching "))
    behaviour = ("oracle γ 0.05, e 0, δ 0.1, schedule exp:0.1, active learning with Delay(mean=0.3, sd=0.0), "
                 "credit 9 steps (0.3 s) back")
    assert first == f"teaching pendulum (Pendulum-v1) with gpc (preset tuned), {behaviour}, 1 episode, seed 0"
    session = json.loads(captured.out)
    assert session["credit_delay_steps"] == 9 and session["credit_delay_seconds"] == 0.3
    assert behaviour in describe_session(session)  # what `gpc inspect` prints from the recording's header


def test_episodes_zero_is_refused_as_evaluate_refuses_it(capsys):
    assert main(["teach", "pendulum", "--episodes", "0"]) == 2
    assert capsys.readouterr().err.strip() == "gpc: error: --episodes must be at least 1 to teach, got 0"
    assert main(["evaluate", "p.npz", "--episodes", "0"]) == 2
    assert "--episodes must be at least 1 to evaluate a policy" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ what a person reads
def _record(episode: int, ret: float, **kw) -> EpisodeRecord:
    return EpisodeRecord(episode, ret, 200, np.array([2]), 2, 3, 0.1, 0.5, **kw)


def test_an_interrupted_episode_is_marked_and_left_out_of_the_returns():
    from gpc.app.progress import summary_table

    history = History([_record(0, -900.0), _record(1, -300.0), _record(2, -5.0, interrupted=True)],
                      interrupted=True)
    text = summary_table(history)
    row = text.splitlines()[2]
    assert row.startswith("| 3 (interrupted) |")
    assert "| -900.0 | -600.0 | -300.0 |" in row  # first, mean and best of the two complete episodes
    assert "episode 3 was interrupted after 200 steps (return -5.0): left out of the returns above" in text
    alone = summary_table(History([_record(0, -5.0, interrupted=True)], interrupted=True))
    assert "| — | — | — |" in alone.splitlines()[2]
    cut = summary_table(History([_record(0, -900.0), _record(1, -1.0, cut_by_budget=True)]))
    assert "episode 2 was cut by the step budget" in cut and "| -900.0 | -900.0 | -900.0 |" in cut
    evaluation = summary_table(History([_record(0, 1.0)]), np.array([1.0, 3.0]))
    assert evaluation.endswith(f"no-feedback evaluation over 2 episodes: 2.0 ± {np.std([1, 3], ddof=1):.1f}")


def test_the_progress_bar_counts_without_an_episode_count(pendulum):
    from gpc.app.progress import ProgressBar

    stream = io.StringIO()
    bar = ProgressBar(stream)
    bar.on_session_start(SessionInfo(pendulum, None, None, None, 0, total_steps=500))
    bar.on_episode_end(_record(0, -1.0))
    bar.on_episode_end(_record(1, -2.0, cut_by_budget=True))
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("  episode   1  return") and "(cut by the step budget)" in lines[1]


def test_evaluate_gives_the_sample_sd(tmp_path, capsys, pendulum):
    policy = gpc.make_learner("gpc", pendulum).save(tmp_path / "p.npz")
    assert main(["evaluate", str(policy), "--episodes", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["std"] == pytest.approx(np.std(result["returns"], ddof=1))
    assert main(["evaluate", str(policy), "--episodes", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["std"] is None  # one episode has no spread


def test_a_failed_output_check_in_evaluate_leaves_no_lock(tmp_path, capsys, pendulum):
    policy = gpc.make_learner("gpc", pendulum).save(tmp_path / "p.npz")
    existing = tmp_path / "watch.rrd"
    existing.write_bytes(b"keep me")
    assert main(["evaluate", str(policy), "--episodes", "1", "--save", str(existing), "--viewer", "none"]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert not (tmp_path / ".watch.rrd.lock").exists() and existing.read_bytes() == b"keep me"


def test_envs_prints_numbers_at_a_sensible_precision(capsys):
    assert main(["envs"]) == 0
    text = capsys.readouterr().out
    assert "c_p=0.001174 " in text and "weights=[4.416, 2.671, 15.31]" in text
    assert not re.search(r"\d\.\d{7,}", text)  # no float in full (0.001174 is four significant digits)
    assert "a person teaches at 20 steps/s" in text
    assert main(["envs", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["preset_gpc"]["policy_variance"] == gpc.presets.preset("pendulum", "gpc").policy_variance
    assert [r["person_pace"] for r in rows] == [TASKS[name].person_pace for name in ENVS]


# ------------------------------------------------------------------------------------------ the other commands
def _sub(*path: str) -> argparse.ArgumentParser:
    parser = build_parser()
    for name in path:
        parser = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
    return parser


def test_the_study_and_tune_help_say_what_each_argument_is():
    plan = {a.dest: a for a in _sub("study", "plan")._actions}
    assert plan["participant"].required and "Latin square" in plan["participant"].help
    report = {a.dest: a for a in _sub("study", "report")._actions}
    assert "gpc study run --out DIR" in report["dir"].help
    tune = _sub("tune")
    assert tune.format_usage().rstrip().endswith(" ENV") and "ENV" in tune.format_help()


def test_replay_takes_a_preset_file_as_teach_does(tmp_path, pendulum):
    from gpc.app.replay import ReplayOptions, _other_learner

    preset = tmp_path / "best.toml"
    preset.write_text('base = "paper"\n\n[pendulum.gpc]\nconstant_rate = 0.07\n')
    args = _sub("replay").parse_args(["r.rrd", "--policy-out", "p.npz", "--learner", "gpc", "--preset", str(preset),
                                      "--set", "threshold=0.3"])
    learner = _other_learner(ReplayOptions.from_args(args), pendulum, gpc.envs.resolve("pendulum"))
    assert (learner.config.constant_rate, learner.config.threshold) == (0.07, 0.3)
    assert learner.config.human_variance == gpc.presets.preset("pendulum", "gpc", "paper").human_variance
    with pytest.raises(CLIError, match="--set changes another learner's settings"):
        ReplayOptions(recording=Path("r.rrd"), policy_out=Path("p.npz"), settings=(("threshold", "0.3"),))


def test_every_per_task_constant_is_read_from_the_task_table():
    from gpc.app import experiments as ex
    from gpc.app.experiments import claims
    from gpc.app.tune.command import TuneOptions, task_of

    assert set(TASKS) == set(ENVS) == set(ex.ENVS)
    # The disagreements were kept as each command had them: 20 Cart-Pole episodes in the paper's studies, 10 in
    # gpc tune (the learning benchmark's cell).
    assert {r.episodes for r in ex.plan("robustness", 1, envs=("cartpole",)) if r.case != ex.UNTAUGHT} == \
        {TASKS["cartpole"].episodes} == {20}
    assert task_of(TuneOptions(env="cartpole")).episodes == TASKS["cartpole"].tune_episodes == 10
    similar = next(c for c in claims.CLAIMS if c.id == "pendulum-final-similar").comparisons[0]
    assert similar.margin == TASKS["pendulum"].margin
    assert all(c.a[5] == TASKS[c.a[1]].teacher_gamma for claim in claims.TEACHER_CLAIMS for c in claim.comparisons)
    reproduce = " ".join(_sub("reproduce").format_help().split())
    assert "pendulum 30, cartpole 20, lunarlander 50" in reproduce


def test_reproduce_checks_its_options_before_any_run():
    from gpc.app.experiments.command import ReproduceOptions, planned_runs

    for kwargs, message in (({"envs": "moon"}, "--envs takes"), ({"seeds": 0}, "at least 1"),
                            ({"study": "robustness", "teacher_models": "delay"}, "option of the teachers study"),
                            ({"study": "teachers", "teacher_models": "tired"}, "--teacher-models takes")):
        with pytest.raises(CLIError, match=message):
            ReproduceOptions(**kwargs)
    runs = planned_runs(ReproduceOptions(study="teachers", seeds=1, envs="cartpole", teacher_models="oracle,delay"))
    assert {r.case for r in runs} == {"oracle", "delay", "delay+credit"} and {r.env for r in runs} == {"cartpole"}


def test_tune_refuses_what_it_cannot_search(tmp_path):
    from gpc.app.tune.command import TuneOptions, task_of

    with pytest.raises(CLIError, match="needs the oracle's reference controller"):
        task_of(TuneOptions(env="MountainCarContinuous-v0"))
    with pytest.raises(CLIError, match="--address needs --backend ray"):
        TuneOptions(env="cartpole", address="auto")
    with pytest.raises(CLIError, match="leave out --feedback-rate"):
        TuneOptions(env="cartpole", episodes=3, conditions=((0.2, 0.0, 1, -150.0),))


# ------------------------------------------------------------------------------------------ the paper's equations
# The paper numbers only the equations it refers to (mathtools' showonlyrefs): (4) the SE kernel, (5) the Matérn
# kernel, (8) the adaptive learning rate, (9) active learning. Each citation's paragraph names what it cites.
EQUATIONS = {4: ("squared",), 5: ("matérn",), 8: ("σ_p", "learning rate", "alr"), 9: ("c_a", "query")}


def test_one_numbering_of_the_paper_s_equations_everywhere():
    cited = re.compile(r"\b[Ee]q\. ?\(?(\d+)\)?")
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    files += [p for folder in ("gpc", "teachers", "viz") for p in sorted((ROOT / folder).rglob("*.py"))]
    seen = set()
    for path in files:
        lines = path.read_text().splitlines()
        for n, line in enumerate(lines):
            context = " ".join(lines[max(0, n - 5):n + 3]).lower()
            for match in cited.finditer(line.replace("Rasmussen & Williams eq. 4", "")):
                number = int(match.group(1))
                seen.add(number)
                assert number in EQUATIONS, f"{path.relative_to(ROOT)}:{n + 1} cites eq. {number}: {line.strip()}"
                assert any(word in context for word in EQUATIONS[number]), \
                    f"{path.relative_to(ROOT)}:{n + 1}: eq. {number} is not that"
    assert seen == set(EQUATIONS)
    from gpc.app.teach import settings_help

    assert "(eq. 8)" in settings_help()


def test_the_example_protocol_documents_every_declared_key():
    import tomllib

    from gpc.app.study.protocol import Protocol, load_protocol

    text = (ROOT / "docs" / "study-example.toml").read_text()
    declared = {f.name for f in dataclasses.fields(Protocol) if "constraint" in f.metadata}
    given = set(tomllib.loads(text)["study"])
    study = text.split("[study]", 1)[1].split("\n[", 1)[0]
    commented = set(re.findall(r"^# (\w+) = ", study, re.M))  # the optional keys, shown commented out
    assert given | commented == declared
    protocol = load_protocol(ROOT / "docs" / "study-example.toml")
    assert protocol.pace("pendulum") == 20 and protocol.pace("cartpole") == TASKS["cartpole"].person_pace
    with pytest.raises(ValueError, match=r"\[study\] cue_threshold must be a number in \[0.01, 1\], got 2"):
        gpc.app.study.parse_protocol({"study": {"name": "t", "cue_threshold": 2},
                                      "condition": [{"env": "pendulum", "learner": "gpc"}]})
