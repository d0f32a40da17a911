"""`gpc tune`: search spaces from the declared settings, preset files, the local and Ray searches, resuming."""

from __future__ import annotations

import csv
import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gpc.agent import GPCConfig
from gpc.app import experiments as ex
from gpc.app import tune
from gpc.app.cli import main
from gpc.presets import PAPER_PRESETS, PresetFile, PresetFileError, load_preset_file, preset, write_preset_file

# A tiny task: 2 Cart-Pole episodes per session, 2 sessions per trial.
TINY = ["--episodes", "2", "--seeds", "2", "--eval-episodes", "1"]


def test_the_space_follows_the_declared_ranges() -> None:
    task = tune.Task("pendulum", "gpc", 0.05, 0.2, 2, 2, base="paper")
    dims, start = tune.search_space(task)
    by_name = {d.name: d for d in dims}
    fields = {f.name: f.metadata["constraint"] for f in dataclasses.fields(GPCConfig)}
    paper = PAPER_PRESETS[("pendulum", "gpc")]
    # Variances and length-scales (declared log, unbounded): DECADE either side of Table II's value.
    for name in ("policy_variance", "policy_lengthscale", "human_variance", "human_lengthscale"):
        assert fields[name].log and by_name[name].log
        assert by_name[name].low == pytest.approx(getattr(paper, name) / tune.DECADE)
        assert by_name[name].high == pytest.approx(getattr(paper, name) * tune.DECADE)
    # The GPC-CS weights (Pendulum has 3 states), on a log scale; ν from its choices; c_r from RANGES.
    assert [n for n in by_name if n.startswith("policy_weights")] == [f"policy_weights[{i}]" for i in range(3)]
    assert all(by_name[f"policy_weights[{i}]"].log for i in range(3))
    assert by_name["policy_nu"].choices == tune.NU_CHOICES
    assert (by_name["constant_rate"].low, by_name["constant_rate"].high) == tune.RANGES[("gpc", "constant_rate")][:2]
    # σ_n/√c_p from RANGES, starting at Table II's 0.01.
    assert (by_name[tune.NOISE_RATIO].low, by_name[tune.NOISE_RATIO].high) == tune.RANGES[("gpc", tune.NOISE_RATIO)][:2]
    assert by_name[tune.NOISE_RATIO].log and start[tune.NOISE_RATIO] == pytest.approx(0.01)
    # Every point of the space is a config the settings accept, and the start is Table II's row.
    assert start["policy_variance"] == paper.policy_variance and start["policy_nu"] == paper.policy_nu
    for pick in (lambda d: d.choices[0] if d.choices else d.low, lambda d: d.choices[-1] if d.choices else d.high):
        settings = task.settings({d.name: pick(d) for d in dims})
        config = paper.replace(**settings)
        assert config.human_weights == (*config.policy_weights, 1.0)  # tied, as in every preset
        # The policy's noise is searched against its prior σ; the human model's follows its variance.
        ratio = pick(by_name[tune.NOISE_RATIO])
        assert config.policy_noise / config.policy_variance ** 0.5 == pytest.approx(ratio)
        assert config.human_noise / config.human_variance ** 0.5 == pytest.approx(0.1)
    # GPC-NS searches no weights; COACH its own rates.
    ns = {d.name for d in tune.search_space(tune.Task("pendulum", "gpc-ns", 0.05, 0.0, 2, 2))[0]}
    assert not any(n.startswith("policy_weights") for n in ns) and "human_variance" in ns
    coach = {d.name for d in tune.search_space(tune.Task("cartpole", "coach", 0.05, 0.0, 2, 2))[0]}
    assert coach == {"width", "error_magnitude", "human_rate", "constant_rate"}


def test_preset_files_round_trip_and_refuse_bad_values(tmp_path: Path) -> None:
    table = {("pendulum", "gpc"): {"human_variance": 1.5, "policy_weights": [1.0, 1.0, 2.0], "sparsify": False},
             ("cartpole", "coach"): {"width": 0.4}}
    path = write_preset_file(tmp_path / "p.toml", PresetFile("paper", table), ["a comment"])
    back = load_preset_file(path)
    assert back.base == "paper" and back.settings == table
    assert back.config("pendulum", "gpc") == PAPER_PRESETS[("pendulum", "gpc")].replace(
        human_variance=1.5, policy_weights=(1.0, 1.0, 2.0), sparsify=False)
    assert back.config("lunarlander", "gpc") == preset("lunarlander", "gpc", "paper")  # not named: the base
    bad = {"[pendulum.gpc]\nhuman_variance = -1\n": "human_variance",
           "[pendulum.gpc]\nno_such = 1\n": "unknown setting",
           "[pendulum.gcp]\nhuman_variance = 1\n": "unknown learner",
           'base = "best"\n': "base must be",
           "[pendulum.gpc\n": "not valid TOML"}
    for text, message in bad.items():
        (tmp_path / "bad.toml").write_text(text)
        with pytest.raises(PresetFileError, match=message):
            load_preset_file(tmp_path / "bad.toml")
    with pytest.raises(PresetFileError, match="cannot read"):
        load_preset_file(tmp_path / "missing.toml")


def test_tune_writes_a_preset_a_table_and_a_recording_and_resumes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "search"
    assert main(["tune", "cartpole", "--from", "paper", "--trials", "4", *TINY, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.err.count("  trial ") == 4  # a progress line per finished trial
    first = (out / "trials.jsonl").read_text().splitlines()
    assert len(first) == 4
    records = tune.read_trials(out)
    start = tune.search_space(tune.Task("cartpole", "gpc", 0.05, 0.0, 2, 2, 1, "paper"))[1]
    assert records[0]["params"] == start  # the first trial is the starting point
    best = tune.best_trial(records)
    assert best is not None
    assert best["objective"] == max(r["objective"] for r in records if r["state"] == "complete")
    rows = (out / "trials.csv").read_text().splitlines()
    assert len(rows) == 5 and rows[0].startswith("trial,state,objective")
    assert (out / "tune.rrd").stat().st_size > 0
    found = load_preset_file(out / "best.toml")
    assert found.base == "paper" and found.overrides("cartpole", "gpc") == tune.Task(
        "cartpole", "gpc", 0.05, 0.0, 2, 2, 1, "paper").settings(best["params"])

    # The same folder resumes: the finished trials stay, two more are added. A trial stored before the policy's
    # noise was searched (it followed the variance) counts as one at the start's ratio: here the first, which
    # ran at the start.
    old = [json.loads(line) for line in first]
    assert old[0]["params"].pop(tune.NOISE_RATIO) == start[tune.NOISE_RATIO] == 0.01
    (out / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in old))
    assert main(["tune", "cartpole", "--from", "paper", "--trials", "6", *TINY, "--out", str(out)]) == 0
    assert "4 of 6 trials already" in capsys.readouterr().err
    again = (out / "trials.jsonl").read_text().splitlines()
    assert [json.loads(line) for line in again[:4]] == old and len(again) == 6
    table = list(csv.DictReader((out / "trials.csv").open()))
    assert float(table[0][tune.NOISE_RATIO]) == 0.01 and table[0]["state"] == "complete"

    # Another task in the same folder is refused; the preset is accepted by --from and by reproduce --preset.
    assert main(["tune", "cartpole", "--from", "paper", "--trials", "6", "--episodes", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds a search of another task (cartpole gpc, γ = 0.05, e = 0, 2 episodes" in err
    assert "asked: cartpole gpc, γ = 0.05, e = 0, 3 episodes" in err
    assert main(["tune", "cartpole", "--from", str(out / "best.toml"), "--trials", "1", *TINY,
                 "--out", str(tmp_path / "from-file")]) == 0
    assert tune.read_trials(tmp_path / "from-file")[0]["params"] == pytest.approx(best["params"])
    capsys.readouterr()
    sweep = tmp_path / "sweep"
    assert main(["reproduce", "robustness", "--envs", "cartpole", "--seeds", "1", "--episodes", "1", "--jobs", "2",
                 "--preset", str(out / "best.toml"), "--out", str(sweep)]) == 0
    stored = ex.load_results(sweep)
    gpc_runs = [r["run"] for r in stored.values() if r["run"]["learner"] == "gpc"]
    assert gpc_runs and all(r["preset"] == "paper" for r in gpc_runs)
    assert all(dict(map(tuple, r["overrides"]))["policy_variance"] == pytest.approx(
        found.overrides("cartpole", "gpc")["policy_variance"]) for r in gpc_runs)


def test_bad_tune_input_is_one_line_and_exit_2(tmp_path: Path, capsys) -> None:
    (tmp_path / "pendulum.toml").write_text('base = "paper"\n[pendulum.gpc]\nthreshold = 0.5\n')
    for argv, message in ((["tune", "cartpole", "--from", str(tmp_path / "none.toml")], "cannot read"),
                          (["tune", "cartpole", "--from", str(tmp_path / "pendulum.toml")],
                           "has settings for pendulum gpc, not for cartpole gpc"),
                          (["tune", "nosuchenv"], "nosuchenv"),
                          (["tune", "cartpole", "--time-budget", "-1"], "--time-budget"),
                          (["tune", "cartpole", "--address", "auto"], "--address needs --backend ray")):
        assert main([*argv, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0]


def test_a_start_outside_the_space_and_a_resume_from_elsewhere_are_said(tmp_path: Path, capsys) -> None:
    (tmp_path / "wide.toml").write_text('base = "paper"\n[cartpole.gpc]\nthreshold = 3\n')
    out = str(tmp_path / "o")
    assert main(["tune", "cartpole", "--from", str(tmp_path / "wide.toml"), "--trials", "1", *TINY, "--out", out]) == 0
    err = capsys.readouterr().err
    assert "outside the searched range in threshold 3 → 0.95" in err
    assert "from a preset file (paper with 1 setting changed); 0 of 1 trials already" in err
    assert tune.read_trials(tmp_path / "o")[0]["params"]["threshold"] == 0.95
    # Resuming with another --from keeps the folder's start, and says so.
    assert main(["tune", "cartpole", "--from", "paper", "--trials", "1", *TINY, "--out", out]) == 0
    err = capsys.readouterr().err
    assert "resumes its search from where it started, a preset file (paper with 1 setting changed)" in err
    assert "1 of 1 trials already" in err


def test_without_optuna_the_local_search_is_a_seeded_random_search(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "optuna", None)
    task = tune.Task("cartpole", "gpc", 0.05, 0.0, 2, 2, 1, "paper")
    dims, start = tune.search_space(task)
    found: list[dict] = []
    name = tune.search_local(task, dims, start, [], 3, float("inf"), lambda: False, found.append)
    assert name == "random" and len(found) == 3 and found[0]["params"] == start
    assert all(d.low <= r["params"][d.name] <= d.high for r in found for d in dims if not d.choices)
    again: list[dict] = []
    tune.search_local(task, dims, start, [], 3, float("inf"), lambda: False, again.append)
    assert [r["params"] for r in again] == [r["params"] for r in found]  # seeded
    assert [r["objective"] for r in again] == [r["objective"] for r in found]  # and the trials are seeded too


def test_ctrl_c_keeps_the_finished_trials(tmp_path: Path) -> None:
    out = tmp_path / "search"
    proc = subprocess.Popen([sys.executable, "-m", "gpc", "tune", "pendulum", "--trials", "50", "--episodes", "3",
                             "--seeds", "2", "--eval-episodes", "1", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(tune.read_trials(out)) < 2:
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "resumes" in err
    records = tune.read_trials(out)
    assert 2 <= len(records) < 50
    assert (out / "best.toml").is_file() and len((out / "trials.csv").read_text().splitlines()) == len(records) + 1
    assert json.loads((out / "tune.json").read_text())["env"] == "pendulum"


def test_the_ray_search_runs_through_ray_tune(tmp_path: Path) -> None:
    pytest.importorskip("ray.tune")
    pytest.importorskip("optuna")
    out = tmp_path / "search"
    done = subprocess.run([sys.executable, "-m", "gpc", "tune", "cartpole", "--from", "paper", "--backend", "ray",
                           "--jobs", "2", "--trials", "3", *TINY, "--out", str(out)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    records = tune.read_trials(out)
    assert len(records) == 3 and done.stderr.count("  trial ") == 3
    start = tune.search_space(tune.Task("cartpole", "gpc", 0.05, 0.0, 2, 2, 1, "paper"))[1]
    first = next(r for r in records if r["params"] == pytest.approx(start))
    local = tune.run_trial(tune.Task("cartpole", "gpc", 0.05, 0.0, 2, 2, 1, "paper"), start)
    # A trial's result does not depend on the backend.
    assert first["per_seed"] == pytest.approx(local["per_seed"][:len(first["per_seed"])])
    assert load_preset_file(out / "best.toml").base == "paper"


def test_the_worst_seed_objective_scores_a_trial_by_its_lowest_return(tmp_path: Path, capsys) -> None:
    """For a target every seed must meet: a trial scores its worst seed, and a folder keeps its objective."""
    task = tune.Task("cartpole", "gpc", 0.05, 0.0, 2, 2, 1, "paper", objective="worst")
    assert task.score([150.0, 30.0, 200.0]) == 30.0 and tune.Task(**{**task.as_json(), "objective": "mean"}).score(
        [150.0, 30.0]) == 90.0
    out = tmp_path / "worst"
    assert main(["tune", "cartpole", "--from", "paper", "--trials", "2", *TINY, "--objective", "worst",
                 "--out", str(out)]) == 0
    records = tune.read_trials(out)
    assert all(r["objective"] == min(r["per_seed"]) for r in records if r["state"] == "complete")
    capsys.readouterr()
    assert main(["tune", "cartpole", "--from", "paper", "--trials", "3", *TINY, "--out", str(out)]) == 2
    assert "holds a search of another task" in capsys.readouterr().err
    old = tune.Task.from_json({k: v for k, v in task.as_json().items() if k != "objective"})  # written before
    assert old.objective == "mean"


def test_several_teachers_are_scored_by_the_smallest_margin_over_their_targets(tmp_path: Path, capsys) -> None:
    """``--condition`` tunes for several teachers at once: every seed teaches each, and the objective is the
    smallest (mean return − target) over them, so that ≥ 0 meets every target."""
    task = tune.Task("pendulum", "gpc", 0.2, 0.0, 1, 2, 1, "paper",
                     conditions=[[0.2, 0.0, 1, -150.0], [0.05, 0.2, 2, -300.0]])
    assert task.teachers == [(0.2, 0.0, 1), (0.05, 0.2, 2)]
    # means: −160 and −250; margins −10 and +50
    assert task.score([[-170.0, -200.0], [-150.0, -300.0]]) == pytest.approx(-10.0)
    worst = tune.Task(**{**task.as_json(), "objective": "worst"})
    assert worst.score([[-170.0, -200.0], [-150.0, -300.0]]) == pytest.approx(-20.0)
    out = tmp_path / "both"
    args = ["tune", "pendulum", "--from", "paper", "--trials", "2", "--seeds", "2", "--eval-episodes", "1",
            "--condition", "0.2,0,1,-150", "--condition", "0.05,0.2,1,-300", "--out", str(out)]
    assert main(args) == 0
    records = tune.read_trials(out)
    assert len(records) == 2
    for r in records:
        assert all(len(row) == 2 for row in r["per_seed"])
        if r["state"] == "complete":
            means = np.mean(r["per_seed"], axis=0)
            assert r["objective"] == pytest.approx(min(means[0] + 150.0, means[1] + 300.0))
    # one condition's session equals the single-teacher search's session on the same seed and settings
    single = tune.run_trial(tune.Task("pendulum", "gpc", 0.05, 0.2, 1, 1, 1, "paper"), records[0]["params"])
    assert single["per_seed"][0] == pytest.approx(records[0]["per_seed"][0][1])
    text = (out / "best.toml").read_text()
    assert "target -300" in text and "smallest margin" in text
    assert "/" in (out / "trials.csv").read_text().splitlines()[1]
    capsys.readouterr()
    assert main(["tune", "pendulum", "--from", "paper", "--trials", "3", "--seeds", "2", "--eval-episodes", "1",
                 "--condition", "0.2,0,1,-150", "--out", str(out)]) == 2  # another task in this folder
    assert "holds a search of another task" in capsys.readouterr().err
    assert main(["tune", "pendulum", "--episodes", "3", "--condition", "0.2,0,1,-150", "--out",
                 str(tmp_path / "x")]) == 2
    assert "leave out --feedback-rate" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["tune", "pendulum", "--condition", "0.2,0,1"])
    assert exc.value.code == 2
    assert "expected RATE,ERROR,EPISODES,TARGET" in capsys.readouterr().err
