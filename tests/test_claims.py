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
        assert claim.quote and (claim.section.startswith("V-") or claim.section == "VI")
        assert claim.kind in cl.KINDS and all(c.kind in cl.KINDS for c in claim.comparisons)
        assert claim.comparisons or claim.cannot
    learners = {cell[2] for c in cl.CLAIMS for cell in c.cells()}
    assert learners == {"gpc", "gpc-ns", "coach"}  # GPC-NS's claims are there
    assert {c.id for c in cl.CLAIMS} >= {"ablation-components", "alr-faster", "pendulum-gpc-ns-same",
                                         "cartpole-ns-brittle", "lunar-every-error", "pendulum-final-similar",
                                         "cartpole-coach-takeoff", "al-drastic", "conclusion-every-domain",
                                         "alr-mean-rate-variances"}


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


def test_a_reported_number_is_reproduced_only_within_its_tolerance():
    claim = next(c for c in cl.CLAIMS if c.id == "alr-mean-rate")
    close = [0.037, 0.039, 0.040, 0.038, 0.0385]

    def results(i_rates, iii_rates):
        return {cl.case("i"): runs("cartpole", [200] * 5, rates=[[r] * 10 for r in i_rates]),
                cl.case("iii"): runs("cartpole", [200] * 5, rates=[[r] * 10 for r in iii_rates])}

    held = cl.judge(claim, results(close, [r - 0.001 for r in close]))
    assert held.status == "held" and held.tests[0]["ratio"] == pytest.approx(np.mean(close) / 0.0386, abs=1e-3)
    assert "TOST" in held.tests[0]["test"] and held.tests[2]["passed"]  # and below the static r_c = 0.4
    four_times = cl.judge(claim, results([4 * r for r in close], close))
    assert four_times.status == "not held" and not four_times.tests[0]["passed"] and four_times.tests[1]["passed"]
    assert four_times.tests[0]["ratio"] == pytest.approx(4 * np.mean(close) / 0.0386, abs=1e-3)
    # the σ² reading has its own row: σ_p² + σ_h² over the corrections plus c_r (the rate range's low end)
    sigma2 = next(c for c in cl.CLAIMS if c.id == "alr-mean-rate-variances")
    rows = results(close, close)
    for cell in rows.values():
        for r, v in zip(cell, (0.02, 0.03, 0.028, 0.027, 0.029), strict=True):
            r["correction_variance"] = v - r["rate_range"][0]
    verdict = cl.judge(sigma2, rows)
    assert verdict.tests[0]["mean_a"] == pytest.approx(0.0268) and verdict.status == "not held"


def test_achieving_nothing_is_judged_against_the_untaught_policy_seed_by_seed():
    claim = next(c for c in cl.CLAIMS if c.id == "lunar-coach-fails")
    untaught = runs("lunarlander", [-140, -120, -150, -130, -135])
    for i, r in enumerate(untaught):
        r["run"]["seed"] = i
    def coach(gains):
        out = runs("lunarlander", [u["eval_return"] + g for u, g in zip(untaught, gains, strict=True)])
        for i, r in enumerate(out):
            r["run"]["seed"] = i
        return out
    nothing = {cl.untaught("lunarlander"): untaught,
               **{cl.robust("lunarlander", "coach", e): coach([3, -5, 8, 0, 2]) for e in (0.0, 0.1, 0.2)}}
    verdict = cl.judge(claim, nothing)
    assert verdict.status == "held" and verdict.tests[0]["difference"] == pytest.approx(1.6)
    learned = {**nothing, cl.robust("lunarlander", "coach", 0.1): coach([60, 45, 70, 52, 58])}
    assert cl.judge(claim, learned).status == "not held"  # beyond the ±40 margin: it did learn something


def test_coach_takes_off_later_when_its_rate_starts_low():
    claim = next(c for c in cl.CLAIMS if c.id == "cartpole-coach-takeoff")
    early = [[50, 120, 200, 200, 200, 200]] * 2 + [[40, 110, 190, 200, 200, 200]] * 2
    late = [[20, 30, 60, 90, 130, 180]] * 2 + [[20, 40, 50, 80, 120, 170]] * 2
    rising = [np.linspace(0.2, 1.0, 40) * 0.2 + 0.001 * k for k in range(4)]
    results = {cl.robust("cartpole", "gpc", 0.0): runs("cartpole", [200] * 4, early),
               cl.robust("cartpole", "coach", 0.0): runs("cartpole", [200] * 4, late, rates=rising)}
    verdict = cl.judge(claim, results)
    assert verdict.status == "held", verdict.tests
    assert verdict.tests[0]["mean_a"] == pytest.approx(2.0) and verdict.tests[0]["mean_b"] == pytest.approx(5.0)
    flat = {**results, cl.robust("cartpole", "coach", 0.0): runs("cartpole", [200] * 4, late)}
    assert cl.judge(claim, flat).status == "not held"  # a rate that does not rise does not explain it
