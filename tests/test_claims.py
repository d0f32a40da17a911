"""The verdict logic of ``gpc.app.experiments.claims`` on constructed per-seed results."""

import numpy as np
import pytest

from gpc.app.experiments import claims as cl


def runs(env: str, finals, returns=None, rates=None, corrections=1):
    """Per-seed results with the fields the metrics read."""
    out = []
    for i, final in enumerate(finals):
        curve = returns[i] if returns is not None else [final] * 6
        out.append({"run": {"env": env}, "eval_return": float(final), "rate_range": [0.01, 0.2],
                    "correction_rates": list(rates[i]) if rates is not None else [0.1] * 10,
                    "episodes": [{"return": float(r), "corrections": corrections} for r in curve]})
    return out


def lunar(learner: str, error: float) -> cl.CellKey:
    return cl.robust("lunarlander", learner, error)


LUNAR = next(c for c in cl.CLAIMS if c.id == "lunar-every-error")
CARTPOLE = next(c for c in cl.CLAIMS if c.id == "cartpole-every-error")


def lunar_results(gpc, gpc_ns, coach):
    return {lunar(name, e): runs("lunarlander", values) for name, values in
            (("gpc", gpc), ("gpc-ns", gpc_ns), ("coach", coach)) for e in (0.0, 0.1, 0.2)}


def test_every_claim_of_sec_v_is_in_the_table_with_its_quote():
    ids = [c.id for c in cl.CLAIMS]
    assert len(ids) == len(set(ids))
    for claim in cl.CLAIMS:
        assert claim.quote and claim.section.startswith("V-")
        assert claim.kind in {"superiority", "similarity", "degradation", "convergence", "feedback", "threshold"}
        assert claim.comparisons or claim.cannot
    learners = {cell[2] for c in cl.CLAIMS for cell in c.cells()}
    assert learners == {"gpc", "gpc-ns", "coach"}  # GPC-NS's claims are there
    assert {c.id for c in cl.CLAIMS} >= {"ablation-components", "alr-faster", "pendulum-gpc-ns-same",
                                         "cartpole-ns-brittle", "lunar-every-error", "pendulum-final-similar"}


def test_a_clear_win_holds_with_its_statistics():
    verdict = cl.judge(LUNAR, lunar_results([240, 250, 260, 255], [230, 235, 245, 240], [-100, -90, -120, -110]))
    assert verdict.status == "held"
    assert len(verdict.tests) == 6
    t = verdict.tests[0]
    assert t["n"] == [4, 4] and t["p"] < 0.001 and t["effect_size"] > 5
    assert t["ci95"][0] > 0 and t["difference"] == pytest.approx(251.25 - (-105.0))
    assert t["sd_a"] == pytest.approx(float(np.std([240, 250, 260, 255], ddof=1)), abs=1e-4)


def test_a_tie_is_not_a_win():
    # Cart-Pole caps both learners at 200: equal samples, no win
    results = {cl.robust("cartpole", name, e): runs("cartpole", [200.0] * 5) for name in ("gpc", "coach")
               for e in (0.0, 0.1, 0.2)}
    verdict = cl.judge(CARTPOLE, results)
    assert verdict.status == "not held"
    assert all(t["p"] == 1.0 and not t["passed"] for t in verdict.tests)


def test_a_small_noisy_lead_is_not_a_win():
    verdict = cl.judge(LUNAR, lunar_results([141, 180, 120, 160, 105], [130, 175, 118, 150, 100],
                                            [139, 170, 115, 150, 120]))
    assert verdict.status == "not held"
    assert verdict.tests[0]["p"] > cl.ALPHA


def test_too_few_seeds_is_not_evaluated():
    verdict = cl.judge(LUNAR, lunar_results([240, 250], [230, 240], [-100, -90]))
    assert verdict.status == "not evaluated"
    assert f"at least {cl.MIN_SEEDS} seeds" in verdict.reason and "has 2" in verdict.reason
    assert verdict.tests == []


def test_a_missing_env_is_not_evaluated_and_says_which_cells():
    results = lunar_results([240, 250, 260], [230, 240, 250], [-100, -90, -80])
    verdicts = {v.claim.id: v for v in cl.judge_all(results)}
    assert verdicts["lunar-every-error"].status == "held"
    cartpole = verdicts["cartpole-every-error"]
    assert cartpole.status == "not evaluated" and "cartpole gpc e=0" in cartpole.reason
    assert verdicts["human-validation"].status == "not evaluated"
    assert "human teachers" in verdicts["human-validation"].reason


def test_similarity_needs_the_difference_to_be_inside_the_margin():
    claim = next(c for c in cl.CLAIMS if c.id == "pendulum-final-similar")
    gpc, coach = cl.robust("pendulum", "gpc", 0.0), cl.robust("pendulum", "coach", 0.0)
    close = {gpc: runs("pendulum", [-150, -160, -140, -155, -145]),
             coach: runs("pendulum", [-160, -170, -150, -158, -152])}
    assert cl.judge(claim, close).status == "held"
    assert "TOST" in cl.judge(claim, close).tests[0]["test"]
    far = {gpc: close[gpc], coach: runs("pendulum", [-400, -420, -380, -390, -410])}
    assert cl.judge(claim, far).status == "not held"


def test_degradation_compares_the_losses():
    claim = next(c for c in cl.CLAIMS if c.id == "cartpole-ns-brittle")
    results = {cl.robust("cartpole", "gpc", 0.0): runs("cartpole", [200] * 4, [[190, 195, 200, 185, 198, 200]] * 4),
               cl.robust("cartpole", "gpc", 0.2): runs("cartpole", [200] * 4, [[180, 190, 185, 195, 190, 200]] * 4)}
    brittle = {**results,
               cl.robust("cartpole", "gpc-ns", 0.0): runs("cartpole", [200] * 4, [[190, 200, 195, 200, 190, 195],
                                                                                [180, 200, 195, 200, 190, 195]] * 2),
               cl.robust("cartpole", "gpc-ns", 0.2): runs("cartpole", [50] * 4, [[40, 60, 50, 45, 55, 50],
                                                                                [30, 70, 50, 45, 55, 40]] * 2)}
    verdict = cl.judge(claim, brittle)
    assert verdict.status == "held"
    assert verdict.tests[0]["loss_a"] > 100 and verdict.tests[0]["loss_b"] < 10
    robust = {**brittle, cl.robust("cartpole", "gpc-ns", 0.2): brittle[cl.robust("cartpole", "gpc-ns", 0.0)]}
    assert cl.judge(claim, robust).status == "not held"


def test_convergence_counts_fewer_episodes_as_faster_and_never_as_slowest():
    claim = next(c for c in cl.CLAIMS if c.id == "alr-faster")
    fast = [[100, 196, 200, 200, 200, 200]] * 2 + [[100, 150, 196, 200, 200, 200]] * 2
    slow = [[100, 120, 150, 170, 190, 196]] * 2 + [[100, 120, 150, 170, 180, 190]] * 2  # the last never solves
    results = {cl.case("i"): runs("cartpole", [200] * 4, fast), cl.case("ii"): runs("cartpole", [200] * 4, slow),
               cl.case("iii"): runs("cartpole", [200] * 4, fast), cl.case("iv"): runs("cartpole", [200] * 4, slow)}
    verdict = cl.judge(claim, results)
    assert verdict.status == "held"
    assert verdict.tests[0]["mean_a"] == pytest.approx(2.5) and verdict.tests[0]["mean_b"] == pytest.approx(6.5)
    assert cl.judge(claim, {**results, cl.case("iii"): results[cl.case("iv")]}).status == "not held"


def test_learning_rate_decay_and_its_contrast_with_coach():
    falling = [np.linspace(1.0, 0.2, 40) * 0.2 + 0.001 * k for k in range(4)]
    flat = [np.full(40, 0.2 - 0.001 * k) for k in range(4)]
    results = {cl.rate_cell(g, e): runs("pendulum", [-150] * 4, rates=falling)
               for g in ("gpc", "gpc-ns") for e in (0.0, 0.2)}
    results[cl.rate_cell("coach", 0.0)] = runs("pendulum", [-300] * 4, rates=flat)
    verdicts = {v.claim.id: v for v in cl.judge_all(results)}
    assert verdicts["lr-decays"].status == "held"
    assert verdicts["lr-contrast-coach"].status == "held"
    assert verdicts["lr-gradual"].status == "not held"  # the same fall at 0 % and 20 %: not more gradual


def test_verdicts_are_plain_data_and_deterministic():
    results = lunar_results([240, 250, 260, 255], [230, 235, 245, 240], [-100, -90, -120, -110])
    first = [v.as_json() for v in cl.judge_all(results)]
    assert first == [v.as_json() for v in cl.judge_all(results)]
    assert {d["status"] for d in first} <= {"held", "not held", "not evaluated"}
