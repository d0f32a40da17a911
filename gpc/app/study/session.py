"""Walking a participant (or, to pilot a study, the oracle) through their plan, resuming where it stopped.

Each run is a teaching session stored under ``OUT/<participant>/<run>/`` (``run.json``, ``episodes.csv``,
``policy.npz``, ``recording.rrd``); a run is finished only when its ``run.json`` says so, and the next call
starts at the first unfinished run. After every recorded run a person answers the NASA-TLX raw scales and a
preference in the terminal.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from gpc.app.common import EXIT_INTERRUPTED, CLIError, StopFlag, plural
from gpc.app.study.design import StudyRun, participant_index, plan
from gpc.app.study.protocol import PREFERENCE, TLX_SCALES, Protocol

__all__ = ["ask_questionnaire", "finished", "run_study"]


class _Blinded:
    """The learner under its neutral label: what the dashboard shows names "method A", never the learner."""

    def __init__(self, learner: Any, label: str) -> None:
        self.__dict__["_learner"] = learner
        self.__dict__["name"] = label

    def __getattr__(self, attr: str) -> Any:
        return getattr(self.__dict__["_learner"], attr)

    def __setattr__(self, attr: str, value: Any) -> None:
        setattr(self.__dict__["_learner"], attr, value)


def _namespace(protocol: Protocol, run: StudyRun, teacher: str, keys: Path | None, fps: float | None) -> Any:
    """The arguments ``gpc.app.common`` reads to build this run's learner and teacher."""
    return argparse.Namespace(
        teacher=teacher, keys=keys, correction_hz=10.0, teacher_model=None, credit=None, credit_delay=None,
        fps=fps, seed=run.seed, feedback_rate=protocol.feedback_rate, error_rate=protocol.error_rate,
        delta=0.05, feedback_schedule="constant", active_learning=protocol.active_learning,
    )


def _learner(protocol: Protocol, run: StudyRun, env: Any, ns: Any) -> Any:
    from gpc.app.teacher_options import credit_overrides
    from gpc.registry import LEARNERS, make_learner

    condition = protocol.condition(run.env, run.learner)
    overrides = credit_overrides(ns, env, LEARNERS[run.learner].config_type)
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


def _run_one(protocol: Protocol, run: StudyRun, total: int, participant: str, folder: Path, args: Any,
             person: Any, stream: TextIO, stop: Any) -> dict[str, Any]:
    """Teach one run and store it; returns its row."""
    from gpc.app.common import oracle_for
    from gpc.envs import make_env, resolve
    from gpc.loop import teach

    spec = resolve(run.env)
    env = make_env(spec)
    frame_rate = env.metadata.get("render_fps")
    fps = protocol.pace(run.env, frame_rate) if person is not None else None
    ns = _namespace(protocol, run, "keyboard" if person is not None else "oracle", args.keys, fps)
    try:
        learner = _learner(protocol, run, env, ns)
        teacher = person if person is not None else oracle_for(ns, env, spec)
        observers: list = []
        folder.mkdir(parents=True, exist_ok=True)
        recording = folder / "recording.rrd"
        keys_text = ""
        if person is not None:
            from teachers.keyboard import describe_keymap

            person.keymap = _keymap(args.keys, run.env, env)
            keys_text = describe_keymap(person.keymap)
            if protocol.active_learning:
                from teachers.terminal import QueryCue

                observers.append(QueryCue(protocol.cue_threshold, stream=stream))
        dashboard = None
        if not args.no_record:
            from viz.worker import BackgroundDashboard, DashboardOptions

            viewer = args.viewer if run.kind == "recorded" else "none"
            dashboard = BackgroundDashboard(spec, DashboardOptions(
                save=recording, viewer=viewer, map_size=args.map_size, map_every=1 if person else 5,
                frame_every=1 if person else max(1, round(float(env.metadata.get("render_fps") or 30) / 5)),
                teacher_label="person" if person is not None else "simulated teacher (oracle)",
                keys_text=keys_text, live=fps is not None, blind=True,
                cue_threshold=protocol.cue_threshold if protocol.active_learning and person is not None else None,
                # What the run was, for whoever opens it later; the learner stays behind its label.
                session={"study": protocol.name, "participant": participant, "run": run.index + 1,
                         "label": run.label, "kind": run.kind, "env": run.env, "seed": run.seed,
                         "teacher": "person" if person is not None else "oracle"}))
            observers.append(dashboard)
        if person is not None:
            person.start.new_run(f"run {run.index + 1} of {total} · ", protocol.episodes)
        started = time.time()
        try:
            history = teach(env, _Blinded(learner, run.label), teacher, protocol.episodes, seed=run.seed,
                            observers=observers, stop=stop, max_steps=protocol.max_steps, fps=fps)
        finally:
            if dashboard is not None:
                dashboard.close()
            learner.save(folder / "policy.npz")
    finally:
        env.close()
    # Time taught is what the run takes a person: steps at the protocol's pace, also for an unpaced pilot.
    pace = fps or protocol.pace(run.env, frame_rate)
    episodes = [{
        "episode": e.episode, "return": e.ret, "steps": e.steps, "corrections": int(e.corrections.sum()),
        "person_corrections": sum(src == "person" for c in history.corrections if c.episode == e.episode
                                  for src in c.sources),
        "seconds": e.steps / pace, "wall_seconds": e.wall_time, "interrupted": e.interrupted,
    } for e in history.episodes]
    complete = not history.interrupted and len(history.episodes) == protocol.episodes
    row = {
        "study": protocol.name, "participant": participant, "run": run.index + 1, "run_id": run.run_id,
        "env": run.env, "learner": run.learner, "label": run.label, "kind": run.kind, "repeat": run.repeat,
        "seed": run.seed, "teacher": "oracle" if person is None else "person", "fps": fps,
        "condition": asdict(protocol.condition(run.env, run.learner)), "episodes": episodes,
        "returns": [e["return"] for e in episodes], "corrections": sum(e["corrections"] for e in episodes),
        "time_taught": sum(e["seconds"] for e in episodes), "started": started, "complete": complete,
        "recording": None if args.no_record else "recording.rrd", "policy": "policy.npz", "questionnaire": None,
    }
    _write_json(folder / "run.json", row)
    _write_episodes_csv(folder / "episodes.csv", row)
    return row


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float) + "\n", encoding="utf-8")
    tmp.replace(path)  # a run is finished only when its whole file is there


def _write_episodes_csv(path: Path, row: Mapping[str, Any]) -> None:
    fields = ["participant", "run", "env", "learner", "label", "kind", "repeat", "episode", "return", "steps",
              "corrections", "person_corrections", "seconds"]
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fields, extrasaction="ignore")
        writer.writeheader()
        for e in row["episodes"]:
            writer.writerow({**row, **e})


def finished(folder: Path) -> bool:
    """Whether the run stored in ``folder`` finished."""
    path = folder / "run.json"
    if not path.is_file():
        return False
    try:
        return bool(json.loads(path.read_text(encoding="utf-8")).get("complete"))
    except (json.JSONDecodeError, OSError):
        return False


def run_study(protocol: Protocol, participant: str, out: Path, args: Any, stream: TextIO | None = None,
              read: Callable[[str], str] | None = None) -> int:
    """Walk a participant (or the oracle) through their plan from the first unfinished run; the exit code."""
    stream = stream or sys.stderr
    runs = plan(protocol, participant)
    base = out / participant
    base.mkdir(parents=True, exist_ok=True)
    stored = {"study": protocol.name, "participant": participant, "row": participant_index(protocol, participant),
              "runs": [{**asdict(r), "run_id": r.run_id} for r in runs], "protocol": _protocol_record(protocol)}
    _check_same_plan(base / "plan.json", stored)
    _write_json(base / "plan.json", stored)
    todo = [r for r in runs if not finished(base / r.run_id)]
    if not todo:
        _say(f"{participant} has finished all {plural(len(runs), 'run')} of {protocol.name}.", stream)
        return 0
    person = None
    if args.teacher != "oracle":
        person = _person(args, protocol, todo[0])
    done_now = 0
    try:
        if person is not None:
            first = todo[0].index == 0
            _say(f"\n{protocol.name}\n\n{protocol.instructions}\n" if first else
                 f"\nWelcome back: {plural(len(runs) - len(todo), 'run')} of {len(runs)} are done.", stream)
            if not _wait_for_space(person, stream, "Press Space to begin."):
                return _paused(stream, participant, todo[0])
        else:
            _say(f"piloting {protocol.name} for {participant} with the oracle: "
                 f"{plural(len(todo), 'run')} to go of {len(runs)}", stream)
        with StopFlag() as stop:
            for run in todo:
                if args.max_runs is not None and done_now >= args.max_runs:
                    _say(f"stopping after {plural(done_now, 'run')} as asked; run the same command to go on.",
                         stream)
                    return 0
                screen = (f"\nRun {run.index + 1} of {len(runs)}: {run.kind} {run.repeat} with {run.label} on "
                          f"{run.env}, {plural(protocol.episodes, 'episode')}.")
                if person is not None:
                    if run.index > 0:
                        screen = "\nTake a break if you like." + screen
                    from gpc.envs import make_env, resolve
                    from teachers.keyboard import describe_keymap

                    probe = make_env(resolve(run.env))
                    screen += f"\nThe keys:\n{describe_keymap(_keymap(args.keys, run.env, probe))}"
                    probe.close()
                    if run.kind == "recorded":
                        screen += "\nThis run is recorded."
                _say(screen, stream)
                if person is not None:
                    person.control.end_session = False
                row = _run_one(protocol, run, len(runs), participant, base / run.run_id, args, person, stream,
                               stop)
                if not row["complete"]:
                    if stop.signal is not None:
                        _say(f"\ninterrupted: run {run.index + 1} was not finished and starts over next time.",
                             stream)
                        return EXIT_INTERRUPTED
                    return _paused(stream, participant, run)
                done_now += 1
                returns = row["returns"]
                _say(f"run {run.index + 1} done: {plural(row['corrections'], 'correction')}, last return "
                     f"{returns[-1]:.1f}" if returns else f"run {run.index + 1} done", stream)
                if run.kind == "recorded" and protocol.questionnaire and not args.no_questionnaire \
                        and person is not None:
                    answers = _questionnaire(person, run.label, read, stream)
                    row["questionnaire"] = answers
                    _write_json(base / run.run_id / "questionnaire.json", answers)
                    _write_json(base / run.run_id / "run.json", row)
    finally:
        if person is not None:
            person.close()
    _say(f"\nThank you: {participant} has finished {protocol.name}.", stream)
    return 0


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
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return  # a plan cut short before any run started: written anew
    if not isinstance(before, dict):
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


def _person(args: Any, protocol: Protocol, first: StudyRun) -> Any:
    """The person's teacher for the whole session: keyboard (pynput) or terminal.

    Each run's first episode waits for Space; the others begin as the protocol says.
    """
    from gpc.app.common import teacher_for
    from gpc.envs import make_env, resolve
    from teachers.keyboard import EpisodeStart

    spec = resolve(first.env)
    env = make_env(spec)
    try:
        start = EpisodeStart(protocol.start, countdown=protocol.countdown, first="paused")
        ns = _namespace(protocol, first, args.teacher, args.keys,
                        protocol.pace(first.env, env.metadata.get("render_fps")))
        person = teacher_for(ns, env, spec, start=start)
    finally:
        env.close()
    return person


def _keymap(keys: Path | None, env_name: str, env: Any) -> Any:
    """The key map of a run: ``--keys`` or the environment's default (one teacher serves every environment)."""
    from teachers.keyboard import default_keymap, load_keymap

    k = int(env.action_space.shape[0])
    try:
        return load_keymap(keys, k) if keys is not None else default_keymap(env_name, k)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
