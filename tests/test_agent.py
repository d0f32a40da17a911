import numpy as np
import pytest

from gpc.agent import GPC, GPCConfig
from gpc.registry import load_learner

SMALL = GPCConfig(
    policy_variance=0.25, policy_lengthscale=0.5, policy_nu=1.5, policy_noise=1e-3,
    human_variance=0.5, human_lengthscale=0.3, human_noise=0.05, constant_rate=0.05,
)


def dense_std(kernel, noise, X, Xs):
    if len(X) == 0:
        return np.sqrt(kernel.diag(Xs))
    K = kernel(X) + noise**2 * np.eye(len(X))
    Ks = kernel(X, Xs)
    return np.sqrt(np.clip(kernel.diag(Xs) - np.einsum("ij,ij->j", Ks, np.linalg.solve(K, Ks)), 0, None))


def test_correct_follows_algorithms_2_and_3_step_by_step():
    learner = GPC(SMALL, 1, [-1.0], [1.0])
    script = [(0.0, +1), (0.02, +1), (1.5, -1), (0.01, -1), (-2.0, +1), (1.49, +1)]
    threshold = 0.5 * np.sqrt(SMALL.policy_variance)  # Alg. 3: σ_thres = ½·√σ²
    replaced = []
    for s_value, h in script:
        s = np.array([s_value])
        policy, human = learner.policies[0], learner.human_models[0]
        X_before = np.array(policy.inputs)
        act = learner.act(s)
        a = act.action[0]
        sigma_p = dense_std(policy.kernel, SMALL.policy_noise, X_before, s[None])[0]
        z = np.array([[s_value, a]])
        sigma_h = dense_std(human.kernel, SMALL.human_noise, np.array(human.inputs), z)[0]
        assert act.policy_std[0] == pytest.approx(sigma_p, abs=1e-12)
        assert act.human_std[0] == pytest.approx(sigma_h, abs=1e-12)
        n_before, m_before = len(policy), len(human)
        nearest = int(np.argmin(np.abs(X_before[:, 0] - s_value))) if n_before else -1
        update = learner.correct(s, act.action, np.array([h]))
        replaced.append(bool(update.replaced[0]))
        rate = sigma_p + sigma_h + SMALL.constant_rate  # Alg. 2, line 8
        assert update.rate[0] == pytest.approx(rate, abs=1e-12)
        assert update.target[0] == pytest.approx(np.clip(a + rate * h, -1, 1), abs=1e-12)  # line 9
        assert len(human) == m_before + 1  # line 11
        if n_before and sigma_p < threshold:
            assert update.replaced[0] and len(policy) == n_before
            kept = np.delete(X_before[:, 0], nearest)
            np.testing.assert_allclose(policy.inputs[:-1, 0], kept)
        else:
            assert not update.replaced[0] and len(policy) == n_before + 1
        assert policy.inputs[update.index[0], 0] == s_value
        assert policy.targets[update.index[0]] == pytest.approx(update.target[0])
    # the script was written so that near-duplicate states replace and new regions append
    assert replaced == [False, True, False, True, False, True]
    assert learner.corrections == len(script) and learner.dictionary_size() == replaced.count(False)


def test_constant_rate_when_alr_is_off():
    learner = GPC(SMALL.replace(adaptive_rate=False, fixed_rate=0.4), 1, [-1.0], [1.0])
    update = learner.correct(np.array([0.0]), np.array([0.0]), np.array([1]))
    assert update.rate[0] == 0.4 and update.target[0] == pytest.approx(0.4)


def test_dimensions_without_feedback_are_untouched():
    learner = GPC(SMALL, 2, [-1.0, -2.0], [1.0, 2.0])
    update = learner.correct(np.zeros(2), np.zeros(2), np.array([0, -1]))
    assert np.isnan(update.rate[0]) and update.index[0] == -1
    assert len(learner.policies[0]) == 0 and len(learner.policies[1]) == 1
    assert learner.human_models[1].inputs.shape == (1, 3)  # z = (s, a_1)


def test_normalized_scaling_tracks_running_standard_deviations():
    config = SMALL.replace(scaling="normalized", rebuild_tolerance=0.0)
    learner = GPC(config, 2, [-1.0], [1.0])
    rng = np.random.default_rng(0)
    states = rng.normal(scale=[0.5, 3.0], size=(40, 2))
    for s in states:
        learner.correct(s, learner.act(s).action, np.array([1]))
    expected = np.std(states, axis=0, ddof=1)
    np.testing.assert_allclose(learner.policies[0].kernel.lengthscale, SMALL.policy_lengthscale * expected)
    # with tolerance 0 the factor matches a fresh factorisation with the final length-scales
    gp = learner.policies[0]
    K = gp.kernel(gp.inputs) + config.policy_noise**2 * np.eye(len(gp))
    np.testing.assert_allclose(gp.factor @ gp.factor.T, K, atol=1e-12)


def test_active_learning_probability():
    learner = GPC(SMALL.replace(query_gain=0.5, query_floor=0.02), 1, [-1.0], [1.0])
    act = learner.act(np.array([0.3]))
    assert act.query_probability[0] == pytest.approx(0.5 * np.sqrt(SMALL.human_variance) + 0.02)


def scripted_teaching(learner, target, rng, corrections, low, high):
    dim = learner.observation_dim
    for _ in range(corrections):
        s = rng.uniform(low, high, size=dim)
        act = learner.act(s)
        h = np.sign(target(s) - act.action)
        h[np.abs(target(s) - act.action) < 0.02] = 0
        if h.any():
            learner.correct(s, act.action, h.astype(int))
    probe = rng.uniform(low, high, size=(200, dim))
    mean, _ = learner.predict_policy(probe)
    return np.mean(np.abs(mean - np.array([target(s) for s in probe])))


def test_learns_a_one_dimensional_target():
    rng = np.random.default_rng(1)
    learner = GPC(SMALL, 1, [-1.0], [1.0])
    target = lambda s: np.array([0.8 * np.sin(2 * s[0])])  # noqa: E731
    untaught = np.mean([abs(target(np.array([s]))[0]) for s in np.linspace(-2, 2, 200)])
    error = scripted_teaching(learner, target, rng, 600, -2, 2)
    assert error < 0.1 * untaught + 0.03


def test_learns_a_two_dimensional_target_with_two_actions():
    rng = np.random.default_rng(2)
    learner = GPC(SMALL, 2, [-1.0, -1.0], [1.0, 1.0])
    target = lambda s: np.array([0.6 * np.tanh(s[0] + s[1]), 0.5 * np.cos(s[0]) - 0.2])  # noqa: E731
    grid = np.random.default_rng(9).uniform(-1.5, 1.5, size=(200, 2))
    untaught = np.mean(np.abs([target(s) for s in grid]))
    error = scripted_teaching(learner, target, rng, 1500, -1.5, 1.5)
    assert error < 0.35 * untaught


def test_dictionary_budget_bounds_memory():
    learner = GPC(SMALL.replace(max_policy_points=10, max_human_points=15, sparsify=False), 1, [-1.0], [1.0])
    rng = np.random.default_rng(3)
    for _ in range(100):
        s = rng.uniform(-5, 5, size=1)
        learner.correct(s, learner.act(s).action, np.array([1]))
    assert len(learner.policies[0]) == 10 and len(learner.human_models[0]) == 15


@pytest.mark.parametrize("scaling", ["custom", "normalized"])
def test_save_load_round_trip_is_exact(tmp_path, scaling):
    rng = np.random.default_rng(4)
    learner = GPC(SMALL.replace(scaling=scaling), 3, [-1.0, -2.0], [1.0, 2.0], env_id="test")
    for _ in range(150):
        s = rng.normal(size=3)
        learner.correct(s, learner.act(s).action, rng.integers(-1, 2, size=2))
    path = learner.save(tmp_path / "policy.npz")
    loaded = load_learner(path)
    assert isinstance(loaded, GPC) and loaded.name == learner.name and loaded.env_id == "test"
    probe = rng.normal(size=(30, 3))
    for s in probe:
        a, b = learner.act(s), loaded.act(s)
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.human_std, b.human_std)
    # and it keeps learning identically
    s = probe[0]
    np.testing.assert_array_equal(
        learner.correct(s, learner.act(s).action, np.array([1, -1])).target,
        loaded.correct(s, loaded.act(s).action, np.array([1, -1])).target,
    )


def test_unknown_settings_are_refused():
    with pytest.raises(ValueError, match="unknown GPC setting 'learning_speed'; known: policy_variance"):
        SMALL.replace(learning_speed=3)
