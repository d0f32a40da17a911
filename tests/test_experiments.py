import csv
import os
import subprocess
import sys

import pytest

from gpc.app import studies as ex


def reproduce(*args, cwd):
    return subprocess.run([sys.executable, "-m", "gpc", "reproduce", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_plan_covers_the_paper_grid():
    runs = ex.plan("robustness", seeds=5)
    assert len(runs) == 3 * 3 * 3 * 2 * 5
    assert {r.learner for r in runs} == {"gpc", "gpc-ns", "coach"} and {r.error_rate for r in runs} == {0, 0.1, 0.2}
    assert {r.feedback_rate for r in runs} == {0.05, 0.2}
    lr = ex.plan("learning-rate", seeds=2)
    assert {(r.learner, r.error_rate) for r in lr} == {("gpc", 0.0), ("gpc", 0.2), ("coach", 0.0), ("coach", 0.2)}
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
    expected = 18 + 4 + 4  # robustness on cartpole, learning-rate on pendulum, the four ablation cases
    assert len(runs) == expected
    with (out / "episodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ex.CSV_FIELDS
    assert len(rows) == expected * 2
    assert {r["learner"] for r in rows} == {"gpc", "gpc-ns", "coach"}
    assert sum(1 for r in rows if r["eval_return"] != "") == expected
    summary = (out / "summary.md").read_text()
    for heading in ("## robustness", "## learning-rate", "## active-learning", "## The paper's claims"):
        assert heading in summary
    assert "AL + ALR (case i)" in summary and "learning rate decays" in summary
    assert (out / "curves.rrd").stat().st_size > 0
    # resume: delete two finished runs; only those run again
    for path in sorted(p for p in runs if p.name.startswith("robustness-"))[:2]:
        path.unlink()
    again = reproduce(*args, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    # the first stage has every run but the ablation's two follow-ups; two of those are to do again
    assert f"{expected - 2} runs, {expected - 2 - 2} already done" in again.stderr
    assert again.stderr.count("final return") == 2
    assert len(list((out / "runs").glob("*.json"))) == expected


def test_claims_are_judged_from_the_numbers():
    def result(study, env, learner, error, rate, final, returns, case="", lr=None):
        run = ex.Run(study, env, learner, error, rate, 0, len(returns), case=case)
        return {"run": {**run.__dict__}, "key": run.key, "eval_return": final,
                "episodes": [{"return": r, "corrections": 1, "feedback_rate": 0.1, "mean_learning_rate": 0.1,
                              "normalised_learning_rate": (lr or [0.5] * len(returns))[i], "dictionary_size": 1,
                              "effective_gamma": 0.1} for i, r in enumerate(returns)]}

    results = []
    for env, good, bad in (("pendulum", -150, -500), ("cartpole", 200, 120), ("lunarlander", 250, -50)):
        results.append(result("robustness", env, "gpc", 0.0, 0.05, good, [good] * 3))
        results.append(result("robustness", env, "coach", 0.0, 0.05, bad, [bad] * 3))
    results.append(result("learning-rate", "pendulum", "gpc", 0.0, 0.05, -150, [-900, -300, -150, -150, -150, -150],
                          lr=[0.9, 0.8, 0.7, 0.3, 0.2, 0.1]))
    cells = ex.summarize_runs(results)
    verdicts = {claim: held for claim, held, _ in ex.claims(cells)}
    assert verdicts["GPC beats COACH in final performance on all three tasks (γ = 5 %, e = 0)"] is True
    assert verdicts["COACH fails on Lunar Lander (final return below the 200 that counts as solved)"] is True
    assert verdicts["GPC's learning rate decays as learning converges (first vs last 3 episodes)"] is True
    text = ex.write_summary(__import__("pathlib").Path(os.devnull), cells)
    assert "- **held**: GPC beats COACH in final performance on all three tasks" in text
    assert "did NOT hold" not in text


def test_a_failing_run_is_reported_and_the_others_are_kept(tmp_path):
    good = ex.Run("robustness", "cartpole", "gpc", 0.0, 0.2, 0, 1)
    bad = ex.Run("robustness", "cartpole", "gpc", 0.0, 0.2, 1, 1, overrides=(("no_such_setting", 1),))
    with pytest.raises(ex.SweepError, match="1 of 2 runs failed.*unknown GPC setting"):
        ex.run_sweep([good, bad], tmp_path, jobs=1)
    assert (tmp_path / "runs" / f"{good.key}.json").is_file()
    assert not (tmp_path / "runs" / f"{bad.key}.json").exists()
