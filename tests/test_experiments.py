import csv
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from gpc.app import experiments as ex
from gpc.app.experiments.claims import CLAIMS
from gpc.envs import TASKS
from gpc.stats import walking_mean


def reproduce(*args, cwd):
    return subprocess.run([sys.executable, "-m", "gpc", "reproduce", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_plan_covers_the_paper_grid():
    runs = ex.plan("robustness", seeds=5)
    untaught = [r for r in runs if r.case == ex.UNTAUGHT]
    assert len(runs) == 3 * 3 * 3 * 5 + 3 * 5 and len(untaught) == 3 * 5
    assert all(r.episodes == 0 for r in untaught)  # the policy every learner starts from, evaluated only
    assert {r.learner for r in runs} == {"gpc", "gpc-ns", "coach"} and {r.error_rate for r in runs} == {0, 0.1, 0.2}
    assert {r.feedback_rate for r in runs if r.case != ex.UNTAUGHT} == {0.05}  # the paper's γ
    ours = ex.plan("robustness", seeds=5, rates=(0.05, 0.2))
    assert {r.feedback_rate for r in ours if r.case != ex.UNTAUGHT} == {0.05, 0.2}
    assert len(ours) == 2 * len(runs) - 3 * 5  # the untaught policy once
    # the reproduction's seeds miss every seed the presets were searched, hand-tuned or checked on
    assert {r.seed for r in runs} == set(range(ex.FIRST_SEED, ex.FIRST_SEED + 5)) and not ex.overlap(
        r.seed for r in ex.plan("robustness", seeds=10))
    assert ex.overlap(range(0, 3)) and ex.overlap([2_000_001])
    # both presets; a learner whose presets agree (COACH) runs once, as "tuned", and serves both
    both = ex.plan_presets("robustness", 2, envs=["cartpole"])
    assert {r.preset for r in both if r.learner == "gpc"} == {"paper", "tuned"}
    assert {r.preset for r in both if r.learner == "coach"} == {"tuned"} and ex.shared("cartpole", "coach")
    assert len({r.key for r in both}) == len(both)
    assert ex.plan_presets("robustness", 2, envs=["cartpole"], presets=("paper",)) == [
        r for r in both if r.preset == "paper" or ex.shared(r.env, r.learner)]
    lr = ex.plan("learning-rate", seeds=2)
    assert {(r.learner, r.error_rate) for r in lr} == {(g, e) for g in ("gpc", "gpc-ns", "coach") for e in (0.0, 0.2)}
    al = ex.plan("active-learning", seeds=1)
    assert [r.case for r in al] == ["i", "ii"] and all(r.active_learning for r in al)
    assert dict(al[1].overrides)["adaptive_rate"] is False and dict(al[1].overrides)["fixed_rate"] == 0.4
    with pytest.raises(ValueError, match="unknown study"):
        ex.plan("everything", 1)


def test_tiny_reproduce_end_to_end_and_resume(tmp_path):
    out = tmp_path / "rep"
    args = ["all", "--seeds", "1", "--episodes", "2", "--envs", "cartpole", "--jobs", "2", "--out", str(out)]
    run = reproduce(*args, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    runs = list((out / "runs").glob("*.json"))
    # robustness on cartpole, learning-rate on pendulum, the ablation's i and ii, under both presets (the shared
    # learners once), and the ablation's follow-ups iii and iv of each preset's i and ii
    planned = [r for study in ex.STUDIES for r in ex.plan_presets(study, 1, 2, ["cartpole"])]
    follow_ups = 2 * 2
    expected = len(planned) + follow_ups
    assert len(runs) == expected
    with (out / "episodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ex.CSV_FIELDS
    untaught = sum(r.case == ex.UNTAUGHT for r in planned)
    assert untaught == 1 and len(rows) == (expected - untaught) * 2 + untaught
    assert {r["learner"] for r in rows} == {"gpc", "gpc-ns", "coach"}
    assert sum(1 for r in rows if r["eval_return"] != "") == expected
    summary = (out / "summary.md").read_text()
    for heading in ("## robustness", "## learning-rate", "## active-learning", "## The paper's claims"):
        assert heading in summary
    assert "AL combined with ALR has superior performance." in summary
    assert "not evaluated" in summary  # one seed: no claim can be tested
    n = len(CLAIMS)  # ... and none is said to hold or fail, under either preset
    assert f"Table II: 0 held, 0 not held, {n} not evaluated; tuned: 0 held, 0 not held, {n} not evaluated" in summary
    assert "nan" not in summary and "out of sample" in summary and f"Training seeds {ex.FIRST_SEED} (" in summary
    data = json.loads((out / "summary.json").read_text())
    assert list(data["presets"]) == ["paper", "tuned"] and data["seeds"]["out_of_sample"]
    assert all(len(data["presets"][p]["claims"]) == n for p in ex.PRESETS)
    # the terminal is spared the claims whose cells the run lacks (the file keeps them)
    absent = sum("(not in this run" in line for line in summary.splitlines())
    assert absent and "(not in this run" not in run.stdout
    assert f"{absent} claims not evaluated: this run has none of their cells (summary.md lists them)." in run.stdout
    assert (out / "summary.json").is_file()
    assert (out / "curves.rrd").stat().st_size > 0
    # resume: delete two finished runs; only those run again
    for path in sorted(p for p in runs if p.name.startswith("robustness-"))[:2]:
        path.unlink()
    again = reproduce(*args, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    # the first stage has every run but the ablation's follow-ups; two of those are to do again
    assert f"{len(planned)} runs, {len(planned) - 2} already done" in again.stderr
    assert again.stderr.count("final return") == 2
    assert len(list((out / "runs").glob("*.json"))) == expected


def test_the_summary_has_the_claim_table_and_json(tmp_path):
    def result(env, learner, seed, final):
        run = ex.Run("robustness", env, learner, 0.0, 0.05, seed, 3)
        return {"run": {**run.__dict__}, "key": run.key, "eval_return": final, "rate_range": [0.1, 0.3],
                "correction_rates": [0.3, 0.2, 0.1], "step_alr": 0.2,
                "episodes": [{"episode": i, "return": final, "corrections": 1, "feedback_rate": 0.1,
                              "mean_learning_rate": 0.1, "normalised_learning_rate": 0.5, "dictionary_size": 1,
                              "effective_gamma": 0.1} for i in range(3)]}

    results = {}
    for seed in range(4):
        for learner, base in (("gpc", 250.0), ("gpc-ns", 240.0), ("coach", -100.0)):
            r = result("lunarlander", learner, seed, base + 7 * seed)
            results[r["key"]] = r
    cells = ex.write_outputs(tmp_path, results)
    text = (tmp_path / "summary.md").read_text()
    assert "| claim | section | tuned | comparison | tuned: p, evidence |" in text and "± " in text
    data = json.loads((tmp_path / "summary.json").read_text())["presets"]["tuned"]["claims"]
    by_id = {c["id"]: c for c in data}
    # only e = 0 was run: "for every error rate" cannot be judged, and says which cells are missing
    assert by_id["lunar-every-error"]["status"] == "not evaluated"
    assert "e=0.1" in by_id["lunar-every-error"]["reason"]
    assert by_id["human-validation"]["status"] == "not evaluated"
    assert [v.status for v in ex.verdicts(cells)] == [c["status"] for c in data]
    line = next(x for x in text.splitlines() if x.startswith("| lunarlander, coach"))
    # seeds, mean ± sample sd (ddof = 1; the population sd is 7.8), the mean's 95 % interval (t with 3 df)
    assert "| tuned | 4 | -89.5 ± 9.0 [-103.9, -75.1] |" in line
    assert "nan" not in text


def test_the_ablation_matches_the_feedback_of_i_and_ii():
    runs = ex.plan("active-learning", seeds=2, first_seed=0)
    results = {r.key: {"episodes": [{"corrections": 3 + r.seed, "effective_gamma": 0.2},
                                    {"corrections": 1, "effective_gamma": float("nan")}]} for r in runs}
    follow = ex.follow_up(runs, results)
    assert sorted((r.case, r.seed) for r in follow) == [("iii", 0), ("iii", 1), ("iv", 0), ("iv", 1)]
    assert {(r.seed, r.correction_budget) for r in follow} == {(0, (3, 1)), (1, (4, 1))}
    assert all(not r.active_learning and r.feedback_rates == (0.2, 0.0) for r in follow)


def test_walking_mean_of_three():
    values = np.array([[3.0, 6.0, 9.0, float("nan"), 3.0]])
    assert np.allclose(walking_mean(values), [[3.0, 4.5, 6.0, 7.5, 6.0]])
    assert np.array_equal(walking_mean(values, 1), values, equal_nan=True)


def test_a_failing_run_is_reported_and_the_others_are_kept(tmp_path):
    good = ex.Run("robustness", "cartpole", "gpc", 0.0, 0.2, 0, 1)
    bad = ex.Run("robustness", "cartpole", "gpc", 0.0, 0.2, 1, 1, overrides=(("no_such_setting", 1),))
    with pytest.raises(ex.SweepError, match="1 of 2 runs failed.*unknown GPC setting"):
        ex.run_sweep([good, bad], tmp_path, jobs=1)
    assert (tmp_path / "runs" / f"{good.key}.json").is_file()
    assert not (tmp_path / "runs" / f"{bad.key}.json").exists()


def test_a_stored_run_made_with_other_settings_runs_again(tmp_path):
    run = ex.Run("robustness", "cartpole", "gpc", 0.0, 0.2, 0, 1)
    first = ex.run_sweep([run], tmp_path, jobs=1)[run.key]
    assert first["settings"] == ex.run_settings(run) and first["settings"]["policy_noise"] == 0.1
    path = tmp_path / "runs" / f"{run.key}.json"
    stored = json.loads(path.read_text())
    # As if the preset had changed since the run was stored: its key ("tuned") is the same, its values not.
    stored["settings"]["policy_noise"] = 0.001
    stored["eval_return"] = -1.0
    path.write_text(json.dumps(stored))
    notices = []
    again = ex.run_sweep([run], tmp_path, jobs=1, notice=notices.append)[run.key]
    assert again["eval_return"] == first["eval_return"] and again["settings"] == first["settings"]
    assert notices == ["1 stored run(s) were made with other settings than the presets give now, or evaluated "
                       "otherwise (1 of cartpole gpc (tuned)): running them again"]
    stored = json.loads(path.read_text())
    stored["evaluation"]["episodes"] = 5  # as if evaluated on fewer episodes than EVAL_EPISODES
    path.write_text(json.dumps(stored))
    ex.run_sweep([run], tmp_path, jobs=1, notice=notices.append)
    assert len(notices) == 2 and json.loads(path.read_text())["evaluation"]["episodes"] == ex.EVAL_EPISODES
    stored = json.loads(path.read_text())
    # A run stored before runs kept their settings is taken as it is.
    del stored["settings"]
    stored["eval_return"] = -1.0
    path.write_text(json.dumps(stored))
    assert ex.run_sweep([run], tmp_path, jobs=1, notice=notices.append)[run.key]["eval_return"] == -1.0
    assert len(notices) == 2


def test_the_teachers_study_plans_every_model_with_credit_where_there_is_a_delay():
    import dataclasses
    import hashlib

    import gpc

    runs = ex.plan("teachers", seeds=2)
    per_env = {env: {(r.learner, r.case) for r in runs if r.env == env} for env in ex.ENVS}
    models = set(ex.TEACHER_CASES)
    for env, cells in per_env.items():
        names = models - ({"onedim"} if env != "lunarlander" else set())  # one action dimension: nothing to choose
        assert {(g, m) for g in ex.LEARNERS for m in names} <= cells
        credited = {(g, c) for g, c in cells if c.endswith(ex.CREDIT)}
        delayed = ("delay", "jitter", "human", "anticipate", "hold")
        assert credited == {(g, m + ex.CREDIT) for g in ("gpc", "coach") for m in delayed}
        assert len(cells) == 3 * len(names) + 2 * len(delayed)
    for env in ex.ENVS:  # a delay in seconds becomes steps at the task's own frame rate
        made = gpc.make_env(env)
        assert TASKS[env].frame_rate == made.metadata["render_fps"]
        made.close()
        credit = next(r for r in runs if r.env == env and r.case == "delay+credit" and r.learner == "gpc")
        longest = math.ceil(1.5 * TASKS[env].frame_rate)
        # GPC estimates the delay (0.3 s assumed until it knows), COACH assumes 0.3 s: neither is told the model's
        assert dict(credit.overrides) == {"credit_auto": True, "credit_max_delay": longest,
                                          "credit_delay": round(0.3 * TASKS[env].frame_rate)}
        coach = next(r for r in runs if r.env == env and r.case == "delay+credit" and r.learner == "coach")
        assert dict(coach.overrides) == {"credit_delay": round(0.3 * TASKS[env].frame_rate), "credit_assignment": 1}
        assert credit.teacher_model == "delay=0.3" and credit.feedback_rate == TASKS[env].teacher_gamma
    assert ex.teacher_delay("human") == 0.4 and ex.teacher_delay("lapse=0.3") == 0.0
    # runs of the other studies keep the names they had before the teacher_model field existed
    old = ex.plan("robustness", seeds=1)[0]
    fields = dataclasses.asdict(old)
    del fields["teacher_model"], fields["total_steps"]
    digest = hashlib.sha1(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:10]
    assert old.key.endswith(digest)
    budget = ex.plan("teachers", seeds=1, envs=("pendulum",), total_steps=900)
    assert {r.total_steps for r in budget} == {900} and all("total_steps" not in r.key for r in runs)


def test_reproduce_teachers_end_to_end_judges_its_hypotheses(tmp_path):
    out = tmp_path / "t"
    run = reproduce("teachers", "--seeds", "3", "--episodes", "1", "--envs", "cartpole", "--teacher-models",
                    "oracle,delay", "--jobs", "2", "--out", str(out), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert len(list((out / "runs").glob("*.json"))) == 3 * (2 * 3 + 2)
    summary = (out / "summary.md").read_text()
    assert "## teachers" in summary and "cartpole, gpc (delay+credit)" in summary
    assert "## The teachers study's hypotheses" in summary and "## The paper's claims" not in summary
    found = {c["id"]: c for c in json.loads((out / "summary.json").read_text())["teacher_hypotheses"]}
    for name in ("delay-hurts", "credit-repairs", "credit-recovers"):
        assert found[f"{name}-cartpole"]["status"] in ("held", "not held"), found[f"{name}-cartpole"]
        assert found[f"{name}-pendulum"]["status"] == "not evaluated"
    assert found["lapses-cheap-cartpole"]["status"] == "not evaluated"
    bad = reproduce("teachers", "--teacher-models", "oracle,tired", "--out", str(tmp_path / "x"), cwd=tmp_path)
    assert bad.returncode == 2 and "--teacher-models takes" in bad.stderr and "tired" in bad.stderr
    wrong = reproduce("robustness", "--teacher-models", "oracle", "--out", str(tmp_path / "y"), cwd=tmp_path)
    assert wrong.returncode == 2 and "option of the teachers study" in wrong.stderr
    rates = reproduce("robustness", "--feedback-rates", "0.05,2", "--out", str(tmp_path / "z"), cwd=tmp_path)
    assert rates.returncode == 2 and "--feedback-rates takes comma-separated rates in (0, 1]" in rates.stderr


def test_the_sample_sd_is_undefined_below_two_values():
    from gpc.stats import sample_sd

    assert sample_sd([1.0, 3.0]) == pytest.approx(np.std([1.0, 3.0], ddof=1))
    assert np.isnan(sample_sd([2.0])) and np.isnan(sample_sd([]))
