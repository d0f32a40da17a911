"""`gpc study`: order and blinding as pure functions, a piloted and resumed study, and a scripted participant."""

import contextlib
import csv
import itertools
import json
import os
import subprocess
import sys
import threading
import time
from collections import Counter

import numpy as np
import pytest

from gpc.app.study import (
    balanced_latin_square,
    blind_labels,
    describe_plan,
    paired_test,
    parse_protocol,
    participant_index,
    plan,
)
from tests.test_keyboard import xdotool, xvfb  # noqa: F401  (the fixture)

TWO = """
[study]
name = "two"
practice_runs = 1
recorded_runs = 1
episodes = 2
max_steps = 15
questionnaire = {questionnaire}
[pacing]
pendulum = 50
[[condition]]
env = "pendulum"
learner = "gpc"
[[condition]]
env = "pendulum"
learner = "coach"
"""


def protocol(n_learners=3, **study):
    learners = ["gpc", "gpc-ns", "coach"][:n_learners]
    return parse_protocol({"study": {"name": "t", **study},
                           "condition": [{"env": e, "learner": name} for e in ("pendulum", "cartpole")
                                         for name in learners]})


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_the_latin_square_is_balanced_for_positions_and_neighbours(n):
    rows = [balanced_latin_square(n, r) for r in range(n if n % 2 == 0 else 2 * n)]
    assert all(sorted(row) == list(range(n)) for row in rows)
    for position in range(n):  # every condition in every position equally often
        assert len(set(Counter(row[position] for row in rows).values())) == 1
    pairs = Counter((a, b) for row in rows for a, b in itertools.pairwise(row))
    assert len(pairs) == n * (n - 1) and len(set(pairs.values())) == 1  # every ordered neighbour pair as often


def test_plans_balance_learners_across_participants_and_hide_them():
    p = protocol(3)
    plans = {pid: plan(p, pid) for pid in [f"P{i}" for i in range(1, 7)]}
    assert plan(p, "P1") == plans["P1"]  # deterministic per participant
    for env in ("pendulum", "cartpole"):
        orders = [list(dict.fromkeys(r.learner for r in runs if r.env == env)) for runs in plans.values()]
        for position in range(3):
            assert Counter(o[position] for o in orders) == {"gpc": 2, "gpc-ns": 2, "coach": 2}
    runs = plans["P1"]
    assert [r.kind for r in runs[:4]] == ["practice", "practice", "recorded", "recorded"]  # practice first
    labels = blind_labels(p)
    assert sorted(v for (e, _), v in labels.items() if e == "pendulum") == ["method A", "method B", "method C"]
    shown = describe_plan(runs) + json.dumps([r.public() for r in runs]) + "".join(r.run_id for r in runs)
    assert not any(name in shown for name in ("gpc", "coach"))
    assert "[coach]" in describe_plan(runs, reveal=True)
    # a participant's runs at one place pair across learners: the same episodes
    by_place = {(r.env, r.kind, r.repeat, r.learner): r.seed for r in runs}
    assert by_place[("pendulum", "recorded", 1, "gpc")] == by_place[("pendulum", "recorded", 1, "coach")]
    assert participant_index(protocol(2, participants=["x", "y"]), "y") == 1
    with pytest.raises(ValueError, match="has no number"):  # a hash could give alice and bob one order
        participant_index(protocol(2), "alice")


@pytest.mark.parametrize("study, message", [
    ({"name": "t", "episodes": 0}, "episodes must be a whole number"),
    ({"name": "t", "start": "later"}, "start must be"),
    ({"name": "t", "typo": 1}, "unknown key"),
])
def test_bad_protocols_are_explained(study, message):
    with pytest.raises(ValueError, match=message):
        parse_protocol({"study": study, "condition": [{"env": "pendulum", "learner": "gpc"}]})
    with pytest.raises(ValueError, match="unknown learner"):
        parse_protocol({"study": {"name": "t"}, "condition": [{"env": "pendulum", "learner": "nope"}]})


def test_the_paired_test_is_exact():
    t = paired_test([3.0, 2.0, 5.0, 4.0], [1.0, 1.0, 1.0, 1.0])
    assert t["p"] == pytest.approx(2 / 16) and t["p_min"] == pytest.approx(2 / 16) and t["mean_difference"] == 2.5
    assert paired_test([1.0, -1.0], [0.0, 0.0])["p"] == 1.0


def gpc_cli(*args, cwd, **kwargs):
    return subprocess.run([sys.executable, "-m", "gpc", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120, **kwargs)


def test_a_piloted_study_resumes_and_reports_every_row(tmp_path):
    (tmp_path / "p.toml").write_text(TWO.format(questionnaire="false"))
    first = gpc_cli("study", "run", "p.toml", "--participant", "P1", "--out", "out", "--teacher", "oracle",
                    "--max-runs", "1", "--map-size", "16", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    done = sorted((tmp_path / "out" / "P1").glob("*/run.json"))
    assert len(done) == 1 and "stopping after 1 run as asked" in first.stderr
    stamp = done[0].stat().st_mtime_ns
    # a protocol edited after a participant began is refused for them: their runs would mix two plans
    (tmp_path / "edited.toml").write_text(TWO.format(questionnaire="false").replace("recorded_runs = 1",
                                                                                  "recorded_runs = 2"))
    edited = gpc_cli("study", "run", "edited.toml", "--participant", "P1", "--out", "out", "--teacher", "oracle",
                     "--no-record", cwd=tmp_path)
    assert edited.returncode == 2 and edited.stderr.count("\n") == 1, edited.stderr
    assert "plan from another version of the protocol (recorded_runs changed)" in edited.stderr
    assert sorted((tmp_path / "out" / "P1").glob("*/run.json")) == done
    # a run that was interrupted is not finished: it starts over
    unfinished = tmp_path / "out" / "P1" / plan(parse_protocol(
        __import__("tomllib").loads(TWO.format(questionnaire="false"))), "P1")[1].run_id
    unfinished.mkdir()
    (unfinished / "run.json").write_text(json.dumps({"complete": False}))
    rest = gpc_cli("study", "run", "p.toml", "--participant", "P1", "--out", "out", "--teacher", "oracle",
                   "--no-record", cwd=tmp_path)
    assert rest.returncode == 0 and "3 runs to go of 4" in rest.stderr, rest.stderr
    assert done[0].stat().st_mtime_ns == stamp  # the finished run was not taught again
    assert gpc_cli("study", "run", "p.toml", "--participant", "P2", "--out", "out", "--teacher", "oracle",
                   "--no-record", cwd=tmp_path).returncode == 0
    report = gpc_cli("study", "report", "out", cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    rows = list(csv.DictReader((tmp_path / "out" / "runs.csv").open()))
    expected = [(p, i) for p in ("P1", "P2") for i in (1, 2, 3, 4)]
    assert sorted((r["participant"], int(r["run"])) for r in rows) == expected
    assert all(len(r["returns"].split()) == 2 for r in rows) and (tmp_path / "out" / "curves.rrd").stat().st_size
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "| gpc − coach | final return | 2 |" in summary or "| coach − gpc | final return | 2 |" in summary
    # time taught: the steps at the protocol's pace (pendulum = 50 steps/s), though the pilot ran unpaced
    assert all(float(r["time_taught"]) == pytest.approx(30 / 50) for r in rows)  # 2 episodes of 15 steps
    assert "Not finished" not in summary
    assert gpc_cli("study", "run", "p.toml", "--participant", "P3", "--out", "out", "--teacher", "oracle",
                   "--no-record", "--max-runs", "1", cwd=tmp_path).returncode == 0
    assert gpc_cli("study", "report", "out", cwd=tmp_path).returncode == 0
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "Not finished: P3 (1 of 4 runs); their finished runs are counted." in summary
    bad = gpc_cli("study", "plan", "missing.toml", "--participant", "P1", cwd=tmp_path)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no such protocol file" in bad.stderr


def test_a_scripted_participant_completes_a_two_condition_study(xvfb, tmp_path):  # noqa: F811
    (tmp_path / "p.toml").write_text(TWO.format(questionnaire="true"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "gpc", "study", "run", "p.toml", "--participant", "P1", "--out", "out",
         "--teacher", "keyboard", "--viewer", "none", "--map-size", "16"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
        env={**os.environ, "DISPLAY": xvfb, "PYTHONUNBUFFERED": "1"})
    answers = ["50", "20", "70", "30", "60", "10", "5"]
    proc.stdin.write("\n".join(answers * 2) + "\n")
    proc.stdin.flush()
    lines, stop = [], threading.Event()

    def press_keys():  # the participant corrects now and then
        while not stop.is_set():
            # A press the X server refuses (rarely, under load) is followed by the next 50 ms later; the
            # corrections the runs received are what is checked below.
            with contextlib.suppress(subprocess.CalledProcessError):
                xdotool(xvfb, "key", "Left")
            time.sleep(0.05)

    presser = threading.Thread(target=press_keys, daemon=True)
    presser.start()
    try:
        deadline = time.monotonic() + 120
        for line in proc.stderr:
            lines.append(line)
            if "press Space" in line or "Press Space" in line:
                time.sleep(0.1)
                xdotool(xvfb, "key", "space")
            assert time.monotonic() < deadline, "".join(lines)
        proc.wait(timeout=30)
    finally:
        stop.set()
        presser.join(timeout=20)  # before the fixture stops the X server under its last xdotool call
        if proc.poll() is None:
            proc.kill()
    text = "".join(lines)
    assert proc.returncode == 0, text
    assert "Thank you" in text and "coach" not in text and "gpc " not in text.replace("gpc: ", "")
    runs = [json.loads(p.read_text()) for p in sorted((tmp_path / "out" / "P1").glob("*/run.json"))]
    assert [r["kind"] for r in runs] == ["practice", "recorded", "practice", "recorded"]
    assert all(r["complete"] and r["teacher"] == "person" and (tmp_path / "out" / "P1" / r["run_id"] /
                                                               "recording.rrd").is_file() for r in runs)
    assert sum(r["corrections"] for r in runs) > 0
    recorded = [r for r in runs if r["kind"] == "recorded"]
    assert all(r["questionnaire"]["preference"] == 5 and r["questionnaire"]["tlx_raw"] == np.mean([50, 20, 70, 30,
                                                                                                   60, 10])
               for r in recorded)
    report = gpc_cli("study", "report", "out", cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    rows = list(csv.DictReader((tmp_path / "out" / "runs.csv").open()))
    assert [int(r["run"]) for r in rows] == [1, 2, 3, 4] and all(r["preference"] == "5" for r in rows
                                                                 if r["kind"] == "recorded")


def test_the_papers_protocol_has_no_credit_assignment_unless_asked():
    from pathlib import Path

    from gpc.app.study import load_protocol
    from gpc.app.study.protocol import DEFAULT_INSTRUCTIONS

    example = load_protocol(Path(__file__).resolve().parents[1] / "docs" / "study-example.toml")
    assert example.envs == ["pendulum", "cartpole", "lunarlander"] and not example.credit  # the paper's three tasks
    assert "as fast as possible" in example.instructions and example.instructions == DEFAULT_INSTRUCTIONS.strip()
    off = {c.learner: dict(c.settings) for c in example.conditions if c.env == "cartpole"}
    assert off == {"gpc": {"credit_delay": 0, "credit_auto": False},
                   "coach": {"credit_delay": 0, "credit_assignment": 0}}
    import gpc
    from gpc.agent import GPCConfig
    from gpc.app.options import TeacherOptions
    from gpc.app.registry import credit_overrides

    env = gpc.make_env("cartpole")
    person = credit_overrides(TeacherOptions(teacher="keyboard"), GPCConfig, 12.0)  # the delay found by itself
    assert person["credit_auto"] and gpc.make_learner("gpc", env, **person).remembers_acts
    assert not gpc.make_learner("gpc", env, **{**person, **off["gpc"]}).remembers_acts  # the protocol's off wins
    env.close()
    on = protocol(3, credit=True)
    assert all(not c.settings for c in on.conditions)  # the session's default for a person then applies
    mine = parse_protocol({"study": {"name": "t"}, "condition": [{"env": "pendulum", "learner": "gpc",
                                                                   "settings": {"credit_delay": 4}}]})
    # a condition's own settings win: the delay it gives, not the learner's estimate
    assert dict(mine.conditions[0].settings) == {"credit_delay": 4, "credit_auto": False}


def test_the_report_says_whether_credit_was_on_and_gives_ages_only_in_aggregate(tmp_path):
    from gpc.app.study import report

    def row(participant, learner, credit_settings, teacher="person"):
        episodes = [{"episode": i, "return": -500.0 + 100 * i, "corrections": 3, "person_corrections": 3}
                    for i in range(3)]
        return {"study": "t", "participant": participant, "run": 1 if learner == "gpc" else 2,
                "run_id": f"0{1 if learner == 'gpc' else 2}-pendulum-{learner}", "env": "pendulum",
                "learner": learner, "label": "method A" if learner == "gpc" else "method B", "kind": "recorded",
                "repeat": 1, "seed": 0, "teacher": teacher,
                "condition": {"env": "pendulum", "learner": learner, "preset": "tuned", "settings": credit_settings},
                "episodes": episodes, "returns": [e["return"] for e in episodes], "corrections": 9,
                "time_taught": 30.0, "complete": True, "questionnaire": None}

    def write(rows):
        for r in rows:
            folder = tmp_path / r["participant"] / r["run_id"]
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "run.json").write_text(json.dumps(r))

    write([row(p, "gpc", {"credit_delay": 0, "credit_auto": False}) for p in ("P1", "P2", "P3")]
          + [row(p, "coach", {"credit_delay": 0, "credit_assignment": 0}) for p in ("P1", "P2", "P3")])
    (tmp_path / "participants.toml").write_text('[P1]\nage = 31\nbackground = "Design"\n[P2]\nage = 22\n'
                                                'background = "design"\n[P3]\nbackground = "biology"\n')
    summary = report(tmp_path)["summary"].read_text()
    assert "Credit assignment: off in every run of a person" in summary
    assert "age 22–31 (median 26.5; given by 2 of 3)" in summary
    assert "background biology (1), design (2) (given by 3 of 3)" in summary
    assert "31" not in summary.replace("22–31", "") and "P1 (" not in summary  # never beside an ID
    write([row("P1", "gpc", {})])  # P1's GPC run credited as the session does for a person by default
    assert "Credit assignment: **on** in 1 of 6 runs of a person" in report(tmp_path)["summary"].read_text()
    (tmp_path / "participants.toml").write_text("[P1]\nage = 300\n")
    with pytest.raises(ValueError, match=r"participants.toml: \[P1\] age must be"):
        report(tmp_path)
