"""Walking a participant (or, to pilot a study, the oracle) through their plan, resuming where it stopped.

Each run is a teaching session stored under ``OUT/<participant>/<run>/`` (``run.json``, ``episodes.csv``,
``policy.npz``, ``recording.rrd``); a run is finished only when its ``run.json`` says so, and the next call
starts at the first unfinished run. After every recorded run a person answers the NASA-TLX raw scales and a
preference in the terminal. One person's teacher and one viewer serve the whole session, under one
``contextlib.ExitStack``.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar, TextIO

import numpy as np

from gpc.app.common import EXIT_INTERRUPTED, CLIError, StopFlag, WriteFailed, count, has_display, plural
from gpc.app.options import OptionGroup, TeacherOptions, ViewOptions, option
from gpc.app.outputs import Outputs, make_folder, write_file, writing
from gpc.app.registry import Teaching, credit_overrides, describe_controls, pad_info, person_map, session_clock
from gpc.app.study.design import StudyRun, participant_index, plan
from gpc.app.study.protocol import PREFERENCE, TLX_SCALES, Protocol
from gpc.app.watch import dashboard_for, open_viewer

__all__ = ["StudyRunOptions", "ask_questionnaire", "finished", "run_study"]


@dataclass(frozen=True)
class StudyRunOptions(OptionGroup):
    """What ``gpc study run`` runs: whose plan, from which protocol, into which folder, and what it keeps."""

    title: ClassVar[str] = "the study"

    protocol: Path = option(Path(), "the study's protocol (docs/study-example.toml documents every key)",
                            positional=True, type=Path, metavar="PROTOCOL.toml")
    participant: str = option("", "the participant's ID (letters, digits, '_', '-', '.'): its number, or its place "
                                  "in the protocol's participants, picks their row of the Latin square (P1 the "
                                  "first)", metavar="ID", required=True)
    out: Path = option(Path(), "where the runs are stored", type=Path, metavar="DIR", required=True)
    no_record: bool = option(False, "write no recordings (rows and policies only)", action="store_true")
    no_questionnaire: bool = option(False, "skip the questions after the recorded runs", action="store_true")
    max_runs: int | None = option(None, "stop after N runs this time (run the command again to continue)",
                                  type=count, metavar="N")


@dataclass
class _Study:
    """One session of a participant's plan: what every run of it shares."""

    protocol: Protocol
    options: StudyRunOptions
    teacher: TeacherOptions
    view: ViewOptions
    runs: list[StudyRun]
    stream: TextIO
    person: Any = None
    viewer: tuple[str, Any] = ("none", None)

    @property
    def base(self) -> Path:
        """The participant's folder."""
        return self.options.out / self.options.participant


class _Blinded:
    """The learner under its neutral label: what the dashboard shows names "method A", never the learner."""

    def __init__(self, learner: Any, label: str) -> None:
        self.__dict__["_learner"] = learner
        self.__dict__["name"] = label
        self.__dict__["registry_name"] = learner.name  # the recording's session log: what `gpc replay` rebuilds

    def __getattr__(self, attr: str) -> Any:
        return getattr(self.__dict__["_learner"], attr)

    def __setattr__(self, attr: str, value: Any) -> None:
        setattr(self.__dict__["_learner"], attr, value)


def _learner(study: _Study, run: StudyRun, env: Any, teacher: TeacherOptions, clock: float) -> Any:
    from gpc.registry import LEARNERS, make_learner

    condition = study.protocol.condition(run.env, run.learner)
    overrides = credit_overrides(teacher, LEARNERS[run.learner].config_type, clock)
    overrides.update(condition.settings)
    return make_learner(run.learner, env, variant=condition.preset, **overrides)


def _say(text: str, stream: TextIO) -> None:
    stream.write(text + "\n")
    stream.flush()


def _wait_for_space(person: Any, stream: TextIO, message: str) -> bool:
    """Hold until the person presses Space; False if they pressed Escape instead."""
    person.control.paused = True
    _say(message, stream)
    while person.control.paused:
        if person.control.end_session:
            return False
        time.sleep(0.02)
    return not person.control.end_session


def ask_questionnaire(label: str, read: Callable[[str], str], stream: TextIO) -> dict[str, Any]:
    """NASA-TLX raw (six scales, 0–100) and a 1–7 preference, asked in the terminal; Enter alone skips a scale.

    Returns:
        scale → answer (None where skipped) and ``tlx_raw``, the mean of the answered TLX scales.
    """
    _say(f"\nA few questions about the run you just taught with {label} (Enter alone skips a question).", stream)
    answers: dict[str, Any] = {}
    questions = [(key, text, lo, hi, 0, 100) for key, text, lo, hi in TLX_SCALES]
    key, text, lo, hi = PREFERENCE
    questions.append((key, text.format(label=label), lo, hi, 1, 7))
    for key, text, lo, hi, low, high in questions:
        while True:
            try:
                raw = read(f"  {text}\n  {low} = {lo}, {high} = {hi}: ").strip()
            except EOFError:
                raw = ""
            if not raw:
                answers[key] = None
                break
            try:
                value = int(raw)
            except ValueError:
                value = None
            if value is not None and low <= value <= high:
                answers[key] = value
                break
            _say(f"  please answer with a whole number from {low} to {high}, or Enter to skip", stream)
    given = [answers[k] for k, *_ in TLX_SCALES if answers[k] is not None]
    answers["tlx_raw"] = float(np.mean(given)) if given else None
    return answers


def _run_one(study: _Study, run: StudyRun, stop: StopFlag) -> dict[str, Any]:
    """Teach one run and store it; returns its row."""
    from gpc.envs import make_env, resolve
    from gpc.loop import teach

    protocol, person, folder = study.protocol, study.person, study.base / run.run_id
    spec = resolve(run.env)
    with contextlib.ExitStack() as stack:
        env = make_env(spec)
        stack.callback(env.close)
        frame_rate = env.metadata.get("render_fps")
        fps = protocol.pace(run.env, frame_rate) if person is not None else None
        # The simulated participant is the oracle of the protocol's γ and e; a person's learner credits as for
        # a person in gpc teach.
        teacher_options = TeacherOptions(
            teacher=study.teacher.teacher if person is not None else "oracle", keys=study.teacher.keys,
            feedback_rate=protocol.feedback_rate, error_rate=protocol.error_rate,
            active_learning=protocol.active_learning)
        clock = session_clock(teacher_options.teacher, fps, run.env, env)
        learner = _learner(study, run, env, teacher_options, clock)
        teacher = person if person is not None else Teaching.choose(teacher_options).build(env, spec, run.seed, clock)
        make_folder(folder, "the run's folder")
        recording = None if study.options.no_record else folder / "recording.rrd"
        outputs, room = stack.enter_context(Outputs()), _run_bytes(study.options)  # checked before the run starts
        if recording is not None:  # written in place by the dashboard worker: the file itself is locked too
            outputs.file(recording, "the run's recording", overwrite=True, in_place=True, need_bytes=room)
        else:
            outputs.file(folder / "policy.npz", "the run's policy", overwrite=True, need_bytes=room)
        observers, dashboard = _observers(study, run, spec, env, fps, folder)
        if person is not None:
            person.start.new_run(f"run {run.index + 1} of {len(study.runs)} · ", protocol.episodes)
        unplugged = Teaching.outcome(person).get("pad_unplugged", 0)
        started = time.time()
        try:
            history = teach(env, _Blinded(learner, run.label), teacher, protocol.episodes, seed=run.seed,
                            observers=observers, stop=stop, max_steps=protocol.max_steps, fps=fps)
        finally:
            if dashboard is not None:
                dashboard.close()
            with writing(folder / "policy.npz", "the run's policy"):
                learner.save(folder / "policy.npz")
    # A run is complete only with a whole recording: one cut short (the worker killed, a full disk) is run again.
    from gpc.app.teach import recording_problem

    problem = recording_problem(recording, history) if dashboard is not None else ""
    row = _row(study, run, history, fps, protocol.pace(run.env, frame_rate), started, problem)
    if pad_info(person) is not None:  # the pad, and how often it was unplugged in this run
        row.update(pad=pad_info(person), pad_unplugged=Teaching.outcome(person)["pad_unplugged"] - unplugged)
    _write_json(folder / "run.json", row)
    _write_episodes_csv(folder / "episodes.csv", row)
    if problem and stop.signal is None:
        raise WriteFailed(f"run {run.index + 1} is not complete, its recording is not whole: {problem}; it runs "
                          "again next time")
    return row


def _observers(study: _Study, run: StudyRun, spec: Any, env: Any, fps: float | None,
               folder: Path) -> tuple[list, Any]:
    """The run's observers, and its dashboard alone (None without a recording).

    A person's feedback cue and the dashboard recording the run, shown live if the run is recorded; a person's key
    map is set for the run's env.
    """
    protocol, person = study.protocol, study.person
    observers: list = []
    keys_text = ""
    if person is not None:
        person.keymap = _keymap(study.teacher, run.env, env)
        keys_text = describe_controls(person)[1]
        if protocol.active_learning:
            from teachers.terminal import QueryCue

            observers.append(QueryCue(protocol.cue_threshold, stream=study.stream))
    dashboard = None
    if not study.options.no_record:
        mode, process = study.viewer if run.kind == "recorded" else ("none", None)
        dashboard = dashboard_for(
            spec, env, folder / "recording.rrd", mode, process, study.view, person=person is not None,
            paced=fps is not None, label="person" if person is not None else "simulated teacher (oracle)",
            keys_text=keys_text, blind=True,
            cue_threshold=protocol.cue_threshold if protocol.active_learning and person is not None else None,
            # What the run was, for whoever opens it later; the learner stays behind its label.
            session={"study": protocol.name, "participant": study.options.participant, "run": run.index + 1,
                     "label": run.label, "kind": run.kind, "env": run.env, "seed": run.seed,
                     "teacher": "person" if person is not None else "oracle",
                     **({"pad": pad_info(person)} if pad_info(person) is not None else {})})
        observers.append(dashboard)
    return observers, dashboard


def _row(study: _Study, run: StudyRun, history: Any, fps: float | None, pace: float, started: float,
         recording_problem: str = "") -> dict:
    """The run as ``run.json`` stores it.

    Time taught is what the run takes a person: steps at the protocol's pace, also for an unpaced pilot.
    """
    protocol = study.protocol
    episodes = [{
        "episode": e.episode, "return": e.ret, "steps": e.steps, "corrections": int(e.corrections.sum()),
        "person_corrections": sum(src == "person" for c in history.corrections if c.episode == e.episode
                                  for src in c.sources),
        "seconds": e.steps / pace, "wall_seconds": e.wall_time, "interrupted": e.interrupted,
    } for e in history.episodes]
    complete = not history.interrupted and len(history.episodes) == protocol.episodes and not recording_problem
    return {
        "study": protocol.name, "participant": study.options.participant, "run": run.index + 1,
        "run_id": run.run_id, "env": run.env, "learner": run.learner, "label": run.label, "kind": run.kind,
        "repeat": run.repeat, "seed": run.seed, "teacher": "oracle" if study.person is None else "person",
        "fps": fps, "condition": asdict(protocol.condition(run.env, run.learner)), "episodes": episodes,
        "returns": [e["return"] for e in episodes], "corrections": sum(e["corrections"] for e in episodes),
        "time_taught": sum(e["seconds"] for e in episodes), "started": started, "complete": complete,
        "recording": None if study.options.no_record else "recording.rrd", "policy": "policy.npz",
        "recording_problem": recording_problem or None, "questionnaire": None,
    }


def _write_json(path: Path, data: Any) -> None:
    # Whole or not at all: a run is finished only when its whole file is there.
    write_file(path, json.dumps(data, indent=2, default=float) + "\n", path.name)


def _write_episodes_csv(path: Path, row: Mapping[str, Any]) -> None:
    fields = ["participant", "run", "env", "learner", "label", "kind", "repeat", "episode", "return", "steps",
              "corrections", "person_corrections", "seconds"]
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fields, extrasaction="ignore")
    writer.writeheader()
    for e in row["episodes"]:
        writer.writerow({**row, **e})
    write_file(path, text.getvalue(), path.name)


def finished(folder: Path) -> bool:
    """Whether the run stored in ``folder`` finished."""
    path = folder / "run.json"
    if not path.is_file():
        return False
    try:
        return bool(json.loads(path.read_text(encoding="utf-8")).get("complete"))
    except (ValueError, OSError, AttributeError):  # unreadable, not UTF-8, not JSON, not an object: run again
        return False


def run_study(protocol: Protocol, options: StudyRunOptions, teacher: TeacherOptions, view: ViewOptions,
              stream: TextIO | None = None, read: Callable[[str], str] | None = None) -> int:
    """Walk a participant (or the oracle) through their plan from the first unfinished run; the exit code.

    Args:
        protocol: the study.
        options: whose plan, where it is stored, and what to keep.
        teacher: the kind of teacher (``oracle`` pilots the study) and a person's key map.
        view: the viewer of the recorded runs and the maps' size.
        stream: where the participant reads (stderr by default).
        read: how answers to the questionnaire are read (a line from stdin by default).
    """
    with Outputs() as outputs:  # the participant's folder, locked: two sessions of one participant never run
        participant = options.participant
        runs = plan(protocol, participant)
        study = _Study(protocol, options, teacher, view, runs, stream or sys.stderr)
        outputs.folder(study.base, f"{participant}'s folder", need_bytes=_run_bytes(options))
        return _run_plan(study, teacher, view, read)


def _run_bytes(options: StudyRunOptions) -> int:
    """Room one run may need: its recording (unless --no-record), its policy and its rows."""
    from gpc.app.teach import RECORDING_ROOM

    return (0 if options.no_record else RECORDING_ROOM) + 10_000_000


def _run_plan(study: _Study, teacher: TeacherOptions, view: ViewOptions, read: Callable[[str], str] | None) -> int:
    """The participant's plan, from the first unfinished run (their folder checked and locked)."""
    protocol, options, runs, stream = study.protocol, study.options, study.runs, study.stream
    participant = options.participant
    stored = {"study": protocol.name, "participant": participant, "row": participant_index(protocol, participant),
              "runs": [{**asdict(r), "run_id": r.run_id} for r in runs], "protocol": _protocol_record(protocol)}
    _check_same_plan(study.base / "plan.json", stored)
    _write_json(study.base / "plan.json", stored)
    todo = [r for r in runs if not finished(study.base / r.run_id)]
    if not todo:
        _say(f"{participant} has finished all {plural(len(runs), 'run')} of {protocol.name}.", stream)
        return 0
    with contextlib.ExitStack() as stack:
        if teacher.teacher != "oracle":
            study.person = _person(study, todo[0])
            stack.callback(study.person.close)
        if not options.no_record and any(r.kind == "recorded" for r in todo):
            study.viewer = open_viewer(view, "spawn" if has_display() and study.person is not None else "none",
                                       stack)
        if study.person is not None:
            first = todo[0].index == 0
            _say(f"\n{protocol.name}\n\n{protocol.instructions}\n" if first else
                 f"\nWelcome back: {plural(len(runs) - len(todo), 'run')} of {len(runs)} are done.", stream)
            if not _wait_for_space(study.person, stream, _begin_text(study.person)):
                return _paused(stream, participant, todo[0])
        else:
            _say(f"piloting {protocol.name} for {participant} with the oracle: "
                 f"{plural(len(todo), 'run')} to go of {len(runs)}", stream)
        stop = stack.enter_context(StopFlag())
        code = _run_todo(study, todo, stop, read)
        if code is not None:
            return code
    _say(f"\nThank you: {participant} has finished {protocol.name}.", stream)
    return 0


def _run_todo(study: _Study, todo: list[StudyRun], stop: StopFlag, read: Callable[[str], str] | None) -> int | None:
    """The runs not finished yet, one after another; an exit code where the session ends early, else None."""
    protocol, person, stream = study.protocol, study.person, study.stream
    for done_now, run in enumerate(todo):
        if stop.signal is not None:  # an interrupt stops the study: the next run starts next time
            _say(f"\ninterrupted: the study stops before run {run.index + 1}; run the same command to go on.",
                 stream)
            return EXIT_INTERRUPTED
        if study.options.max_runs is not None and done_now >= study.options.max_runs:
            _say(f"stopping after {plural(done_now, 'run')} as asked; run the same command to go on.", stream)
            return 0
        _say(_run_screen(study, run), stream)
        if person is not None:
            person.control.end_session = False
        row = _run_one(study, run, stop)
        if not row["complete"]:
            if stop.signal is not None:
                _say(f"\ninterrupted: run {run.index + 1} was not finished and starts over next time.", stream)
                return EXIT_INTERRUPTED
            return _paused(stream, study.options.participant, run)
        returns = row["returns"]
        _say(f"run {run.index + 1} done: {plural(row['corrections'], 'correction')}, last return "
             f"{returns[-1]:.1f}" if returns else f"run {run.index + 1} done", stream)
        if stop.signal is not None:  # it ended as the signal came: kept, and the study stops here
            _say(f"\ninterrupted: run {run.index + 1} is kept; run the same command to go on.", stream)
            return EXIT_INTERRUPTED
        if run.kind == "recorded" and protocol.questionnaire and not study.options.no_questionnaire \
                and person is not None:
            answers = _questionnaire(person, run.label, read, stream)
            row["questionnaire"] = answers
            _write_json(study.base / run.run_id / "questionnaire.json", answers)
            _write_json(study.base / run.run_id / "run.json", row)
    return None


def _run_screen(study: _Study, run: StudyRun) -> str:
    """What the participant reads before a run: which run it is, a break, the keys, whether it is recorded."""
    screen = (f"\nRun {run.index + 1} of {len(study.runs)}: {run.kind} {run.repeat} with {run.label} on "
              f"{run.env}, {plural(study.protocol.episodes, 'episode')}.")
    if study.person is None:
        return screen
    from gpc.envs import make_env, resolve

    if run.index > 0:
        screen = "\nTake a break if you like." + screen
    probe = make_env(resolve(run.env))
    try:
        study.person.keymap = _keymap(study.teacher, run.env, probe)  # a gamepad marks the controls it lacks
    finally:
        probe.close()
    heading, text = describe_controls(study.person)
    screen += f"\n{heading[0].upper()}{heading[1:]}:\n{text}"
    return screen + ("\nThis run is recorded." if run.kind == "recorded" else "")


def _protocol_record(protocol: Protocol) -> dict[str, Any]:
    """What of the protocol decides the runs (all of it but the instructions' text), as JSON."""
    record = json.loads(json.dumps(asdict(protocol), default=float))
    record.pop("instructions", None)
    return record


def _check_same_plan(path: Path, now: Mapping[str, Any]) -> None:
    """Refuse to go on with a participant whose stored plan came from another protocol.

    Resuming after the protocol changed would mix runs of two plans in one folder (and in the report): the
    runs a participant finished were made under the old one.
    """
    try:
        before = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return
    except (OSError, ValueError):  # not UTF-8, not JSON
        before = None
    if not isinstance(before, dict):
        # The plan is written whole or not at all, so a damaged one was damaged since: with runs stored beside
        # it, which protocol they were made under cannot be told, and a new plan would hide the difference.
        if any(p.is_dir() and (p / "run.json").exists() for p in path.parent.iterdir()):
            raise CLIError(f"{path} is damaged, and {now['participant']} has runs stored beside it: which protocol "
                           "they were made under cannot be told. Restore the file from a backup, or move the "
                           "participant's folder away and start them again")
        return
    changed = []
    old_protocol = before.get("protocol")
    if isinstance(old_protocol, dict):
        changed = [k for k in sorted(set(old_protocol) | set(now["protocol"]))
                   if old_protocol.get(k) != now["protocol"].get(k)]
    old_runs = [r.get("run_id") for r in before.get("runs", []) if isinstance(r, dict)]
    if not changed and old_runs == [r["run_id"] for r in now["runs"]] and before.get("row") == now["row"]:
        return
    what = f" ({', '.join(changed)} changed)" if changed else " (its runs differ)"
    raise CLIError(f"{path} holds {now['participant']}'s plan from another version of the protocol{what}: the "
                   "finished runs were made under it, so going on would mix two plans. Restore the protocol, "
                   "or give this version its own --out")


def _begin_text(person: Any) -> str:
    """"Press Space to begin.", with a gamepad's pause button and what its session buttons do instead."""
    label = getattr(person, "button_label", None)
    if label is None:
        return "Press Space to begin."
    from teachers.gamepad import SESSION_ROLES

    buttons = ", ".join(f"{label(role)}: {what}" for role, what in SESSION_ROLES.items())
    return f"On the gamepad, {buttons}.\nPress {label('pause')} to begin."


def _paused(stream: TextIO, participant: str, run: StudyRun) -> int:
    _say(f"\nthe session ended at run {run.index + 1}; run the same command to continue ({participant} "
         "resumes there).", stream)
    return 0


def _questionnaire(person: Any, label: str, read: Callable[[str], str] | None, stream: TextIO) -> dict[str, Any]:
    def from_stdin(prompt: str) -> str:
        stream.write(prompt)
        stream.flush()
        line = sys.stdin.readline()
        if not line:
            raise EOFError
        return line

    suspend = getattr(person, "suspend", None)
    if suspend is None:
        person.control.paused = True  # keys typed into the answers must not correct anything
        try:
            return ask_questionnaire(label, read or from_stdin, stream)
        finally:
            person.control.paused = False
            person.clear()
    with suspend():
        return ask_questionnaire(label, read or from_stdin, stream)


def _person(study: _Study, first: StudyRun) -> Any:
    """The person's teacher for the whole session: keyboard (pynput), terminal or gamepad.

    Each run's first episode waits for Space; the others begin as the protocol says.
    """
    from gpc.envs import make_env, resolve
    from teachers.keyboard import EpisodeStart

    protocol = study.protocol
    spec = resolve(first.env)
    env = make_env(spec)
    try:
        start = EpisodeStart(protocol.start, countdown=protocol.countdown, first="paused")
        clock = session_clock(study.teacher.teacher, protocol.pace(first.env, env.metadata.get("render_fps")),
                              first.env, env)
        return Teaching.choose(study.teacher).build(env, spec, first.seed, clock, start=start)
    finally:
        env.close()


def _keymap(teacher: TeacherOptions, env_name: str, env: Any) -> Any:
    """The map of a run: ``--keys`` or ``--pad-map``, else the environment's default (one teacher serves all)."""
    return person_map(teacher, env_name, int(env.action_space.shape[0]))
