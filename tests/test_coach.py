import types

import gymnasium as gym
import numpy as np
import pytest

import gpc
from gpc.agent import GPC, GPCConfig
from gpc.coach import Coach, CoachConfig, default_config
from gpc.learner import PolicyFileError
from gpc.presets import COACH_PRESETS
from gpc.registry import load_learner
from teachers import OracleTeacher

# a 3 × 2 grid over a 2-D state: centres x ∈ {-1, 0, 1}, y ∈ {0, 1}
SMALL = CoachConfig(
    centers_per_dim=(3, 2), low=(-1.0, 0.0), high=(1.0, 1.0), width=1.0,
    error_magnitude=0.5, human_rate=0.3, constant_rate=0.05,
)


def memberships_by_hand(config, s):
    """φ(s) from the definition: Gaussian memberships on every grid point, divided by their sum."""
    axes = [np.linspace(lo, hi, n) for n, lo, hi in zip(config.centers_per_dim, config.low, config.high, strict=True)]
    sigmas = [config.width * (a[1] - a[0]) for a in axes]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))
    m = np.exp(-0.5 * np.sum(((s - grid) / np.array(sigmas)) ** 2, axis=1))
    return m / m.sum()


def test_memberships_are_normalized_gaussians_on_the_grid():
    learner = Coach(SMALL, 2, [-1.0], [1.0])
    rng = np.random.default_rng(0)
    states = rng.uniform(-2, 2, size=(20, 2))
    phi = learner.features(states)
    assert phi.shape == (20, 6)
    np.testing.assert_allclose(phi.sum(axis=1), 1.0, rtol=0, atol=1e-14)
    for s, row in zip(states, phi, strict=True):
        np.testing.assert_allclose(row, memberships_by_hand(SMALL, s), rtol=1e-12, atol=1e-15)
    # far outside the grid: the nearest corner's feature, not 0/0
    far = learner.features(np.array([[1e6, -1e6]]))[0]
    assert np.all(np.isfinite(far)) and far.sum() == pytest.approx(1.0)
    assert np.argmax(far) == np.ravel_multi_index((2, 0), (3, 2)) and far.max() == pytest.approx(1.0)


def test_correct_follows_algorithm_1_step_by_step():
    learner = Coach(SMALL, 2, [-1.0], [1.0])
    script = [((0.1, 0.2), +1), ((0.15, 0.25), +1), ((-0.9, 0.8), -1), ((0.1, 0.2), -1)]
    theta, psi = np.zeros(6), np.zeros(6)
    cfg = SMALL
    for s_value, h in script:
        s = np.array(s_value)
        act = learner.act(s)
        phi = learner.features(s)[0]
        assert act.action[0] == np.clip(theta @ phi, -1, 1)  # line 3
        assert np.all(np.isnan(act.policy_std)) and np.all(np.isnan(act.query_probability))
        update = learner.correct(s, act.action, np.array([h]))
        H = psi @ phi  # line 7
        psi = psi + (cfg.human_rate * (h - H)) * phi  # lines 8–9
        alpha = min(abs(H) + cfg.constant_rate, 1.0)  # line 10, with H before the update
        theta = theta + (alpha * h * cfg.error_magnitude) * phi  # lines 11–12
        np.testing.assert_array_equal(learner.human_weights[0], psi)
        np.testing.assert_array_equal(learner.policy_weights[0], theta)
        assert update.rate[0] == alpha
        assert update.target[0] == np.clip(theta @ phi, -1, 1)
        assert not update.replaced[0] and update.index[0] == -1
    # the first correction at a state has H = 0, so α = c_c; repeated feedback raises it, alternating lowers it
    assert learner.corrections == len(script) and learner.dictionary_size() == 6
    assert learner.last_update is update


def test_rate_from_updated_model_recomputes_h():
    learner = Coach(SMALL.replace(rate_from_updated_model=True), 2, [-1.0], [1.0])
    s = np.array([0.1, 0.2])
    phi = learner.features(s)[0]
    update = learner.correct(s, np.zeros(1), np.array([1]))
    H_after = SMALL.human_rate * phi @ phi  # ψ = β·1·φ after the first update
    assert update.rate[0] == pytest.approx(H_after + SMALL.constant_rate, abs=1e-15)


def test_rate_is_capped():
    learner = Coach(SMALL.replace(constant_rate=0.9, human_rate=1.0), 2, [-1.0], [1.0])
    s = np.array([0.0, 0.0])
    for _ in range(20):
        update = learner.correct(s, learner.act(s).action, np.array([1]))
    assert update.rate[0] == 1.0


def test_dimensions_without_feedback_are_untouched():
    learner = Coach(SMALL, 2, [-1.0, -2.0], [1.0, 2.0])
    update = learner.correct(np.zeros(2), np.zeros(2), np.array([0, -1]))
    assert np.isnan(update.rate[0]) and np.isnan(update.target[0]) and update.rate[1] == SMALL.constant_rate
    assert not learner.policy_weights[0].any() and not learner.human_weights[0].any()
    assert learner.policy_weights[1].sum() == pytest.approx(-SMALL.constant_rate * SMALL.error_magnitude)
    none = learner.correct(np.zeros(2), np.zeros(2), np.array([0, 0]))
    assert np.all(np.isnan(none.rate)) and learner.corrections == 1


def test_credit_assignment_averages_the_delayed_window():
    cfg = SMALL.replace(credit_assignment=3, credit_delay=1)
    learner = Coach(cfg, 2, [-1.0], [1.0])
    states = np.array([[-1.0, 0.0], [-0.5, 0.2], [0.0, 0.4], [0.5, 0.6], [1.0, 0.8], [0.7, 1.0]])
    phis = learner.features(states)
    # at the start of an episode, before the delay has passed, the oldest step stands in for the window
    learner.act(states[0])
    learner.correct(states[0], np.zeros(1), np.array([1]))
    np.testing.assert_array_equal(learner.human_weights[0], SMALL.human_rate * phis[0])
    for s in states[1:]:
        learner.act(s)
    psi = learner.human_weights[0].copy()
    learner.correct(states[5], np.zeros(1), np.array([-1]))
    credited = np.mean(phis[2:5], axis=0)  # lags 1, 2, 3: skip the corrected step, credit the three before
    H = psi @ credited
    np.testing.assert_array_equal(learner.human_weights[0], psi + (SMALL.human_rate * (-1 - H)) * credited)
    # the update's target is still the action at the corrected state
    assert learner.last_update.target[0] == np.clip(learner.policy_weights[0] @ phis[5], -1, 1)
    # a correction of a state never acted in counts as a new step
    psi = learner.human_weights[0].copy()
    new = np.array([-0.2, 0.1])
    learner.correct(new, np.zeros(1), np.array([1]))
    credited = np.mean(phis[3:6], axis=0)
    np.testing.assert_array_equal(learner.human_weights[0], psi + (SMALL.human_rate * (1 - psi @ credited)) * credited)
    # a new episode forgets the trace
    learner.new_episode()
    psi = learner.human_weights[0].copy()
    learner.act(states[1])
    learner.correct(states[1], np.zeros(1), np.array([1]))
    np.testing.assert_array_equal(
        learner.human_weights[0], psi + (SMALL.human_rate * (1 - psi @ phis[1])) * phis[1]
    )


def test_without_credit_assignment_only_the_corrected_state_counts():
    learner = Coach(SMALL, 2, [-1.0], [1.0])
    for s in ([0.9, 0.9], [-0.9, 0.1], [0.3, 0.3]):
        learner.act(np.array(s))
    s = np.array([0.0, 0.5])
    learner.correct(s, np.zeros(1), np.array([1]))
    np.testing.assert_array_equal(learner.human_weights[0], SMALL.human_rate * learner.features(s)[0])


def test_actions_are_clipped():
    learner = Coach(SMALL.replace(error_magnitude=50.0, constant_rate=1.0), 2, [-1.0, 0.0], [1.0, 0.5])
    s = np.array([0.2, 0.4])
    learner.correct(s, learner.act(s).action, np.array([1, -1]))
    assert learner.policy_weights[0] @ learner.features(s)[0] > 1.0
    np.testing.assert_array_equal(learner.act(s).action, [1.0, 0.0])
    mean, std = learner.predict_policy(np.array([s, -s, [3.0, 3.0]]))
    assert mean.shape == std.shape == (3, 2) and np.all(np.isnan(std))
    assert np.all(mean >= [-1.0, 0.0]) and np.all(mean <= [1.0, 0.5])
    np.testing.assert_array_equal(learner.last_update.target, [1.0, 0.0])


def test_batched_predictions_match_the_features():
    rng = np.random.default_rng(1)
    cfg = CoachConfig(centers_per_dim=(3, 4, 2), low=(-1, -1, 0), high=(1, 1, 1), width=(0.5, 1.0, 0.5))
    learner = Coach(cfg, 3, [-5.0, -5.0], [5.0, 5.0])
    learner.policy_weights[:] = rng.normal(size=learner.policy_weights.shape)
    learner.human_weights[:] = rng.normal(size=learner.human_weights.shape)
    states = rng.normal(size=(40, 3))
    phi = learner.features(states)
    np.testing.assert_allclose(learner.predict_policy(states)[0], phi @ learner.policy_weights.T, atol=1e-12)
    np.testing.assert_allclose(learner.predict_human(states), phi @ learner.human_weights.T, atol=1e-12)
    rate = learner.predict_rate(states)
    np.testing.assert_allclose(rate, np.minimum(np.abs(phi @ learner.human_weights.T) + cfg.constant_rate, 1.0))


def test_pendulum_features_are_angle_and_velocity():
    learner = gpc.make_learner("coach", "pendulum")
    theta, omega = 2.5, -3.0
    obs = np.array([np.cos(theta), np.sin(theta), omega])
    np.testing.assert_allclose(learner.features(obs)[0], memberships_by_hand(learner.config, [theta, omega]),
                               atol=1e-14)


def test_save_load_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(4)
    cfg = SMALL.replace(width=(0.7, 0.4), credit_assignment=2, credit_delay=1)
    learner = Coach(cfg, 2, [-1.0, -2.0], [1.0, 2.0], env_id="test")
    for _ in range(100):
        s = rng.uniform(-1.5, 1.5, size=2)
        learner.correct(s, learner.act(s).action, rng.integers(-1, 2, size=2))
    path = learner.save(tmp_path / "policy.npz")
    loaded = load_learner(path)
    assert isinstance(loaded, Coach) and loaded.name == "coach" and loaded.env_id == "test"
    assert loaded.config == cfg and loaded.corrections == learner.corrections
    np.testing.assert_array_equal(loaded.policy_weights, learner.policy_weights)
    np.testing.assert_array_equal(loaded.human_weights, learner.human_weights)
    for s in rng.normal(size=(20, 2)):
        np.testing.assert_array_equal(learner.act(s).action, loaded.act(s).action)
    s = np.array([0.1, 0.3])
    np.testing.assert_array_equal(
        learner.correct(s, learner.act(s).action, np.array([1, -1])).target,
        loaded.correct(s, loaded.act(s).action, np.array([1, -1])).target,
    )


def test_preset_round_trip_through_the_file(tmp_path):
    learner = gpc.make_learner("coach", "pendulum")  # π in the grid's extents survives JSON
    loaded = Coach.load(learner.save(tmp_path / "pendulum"))
    assert loaded.config == COACH_PRESETS["pendulum"] and loaded.env_id == "pendulum"


def test_bad_policy_files_are_refused(tmp_path):
    learner = Coach(SMALL, 2, [-1.0], [1.0])
    learner.correct(np.zeros(2), np.zeros(1), np.array([1]))
    good = learner.save(tmp_path / "good.npz")
    with np.load(good, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    incomplete = tmp_path / "incomplete.npz"
    np.savez(incomplete, **{k: v for k, v in arrays.items() if k != "human_weights"})
    with pytest.raises(PolicyFileError, match="incomplete.npz: the COACH policy is incomplete.*human_weights"):
        load_learner(incomplete)
    wrong_shape = tmp_path / "wrong_shape.npz"
    np.savez(wrong_shape, **{**arrays, "policy_weights": np.zeros((1, 5))})
    with pytest.raises(PolicyFileError, match="policy_weights has shape"):
        Coach.load(wrong_shape)
    gp = GPC(GPCConfig(), 2, [-1.0], [1.0]).save(tmp_path / "gpc.npz")
    with pytest.raises(PolicyFileError, match="not a COACH one"):
        Coach.load(gp)


def test_config_is_validated():
    with pytest.raises(ValueError, match="one value per grid coordinate, got 2, 1 and 1"):
        CoachConfig(centers_per_dim=(3, 3), low=(0.0,), high=(1.0,))
    with pytest.raises(ValueError, match="low < high"):
        CoachConfig(low=(1.0,), high=(1.0,))
    with pytest.raises(ValueError, match="human_rate must be a number ≥ 0, got -0.1"):
        SMALL.replace(human_rate=-0.1)
    with pytest.raises(ValueError, match="credit_delay must be a whole number"):
        SMALL.replace(credit_delay=1.5)
    with pytest.raises(ValueError, match="to_features must be one of"):
        SMALL.replace(to_features="polar")
    with pytest.raises(ValueError, match="exceeds the limit"):
        CoachConfig(centers_per_dim=(10,) * 7, low=(0.0,) * 7, high=(1.0,) * 7)
    with pytest.raises(ValueError, match=r"unknown COACH setting 'sigma'; known: centers_per_dim"):
        SMALL.replace(sigma=3)
    # lists (JSON) become tuples, so configs compare equal
    assert CoachConfig(centers_per_dim=[3, 2], low=[-1, 0], high=[1, 1]) == SMALL.replace(
        error_magnitude=1.0, human_rate=0.3
    )


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="grid has 2 coordinate"):
        Coach(SMALL, 3, [-1.0], [1.0])
    with pytest.raises(ValueError, match="takes states of dimension 3"):
        Coach(SMALL.replace(to_features="pendulum_angle"), 2, [-1.0], [1.0])


def test_make_learner_builds_the_presets():
    learner = gpc.make_learner("coach", "pendulum")
    assert isinstance(learner, Coach) and learner.config == COACH_PRESETS["pendulum"]
    assert learner.env_id == "pendulum" and learner.dictionary_size() == 225
    tweaked = gpc.make_learner("coach", "cartpole", human_rate=0.1)
    assert tweaked.config == COACH_PRESETS["cartpole"].replace(human_rate=0.1)
    with pytest.raises(ValueError, match="unknown COACH setting"):
        gpc.make_learner("coach", "cartpole", lengthscale=1.0)


def test_default_grid_for_other_environments():
    env = gym.make("MountainCarContinuous-v0")
    learner = gpc.make_learner("coach", env)
    env.close()
    assert learner.config.centers_per_dim == (5, 5) and learner.config.to_features == "identity"
    np.testing.assert_allclose(learner.config.low, env.observation_space.low)
    np.testing.assert_allclose(learner.config.high, env.observation_space.high)
    # unbounded (or float32-max) dimensions get [-1, 1]
    fake = types.SimpleNamespace(
        observation_space=gym.spaces.Box(np.array([-np.inf, -3.4e38, 0.0]), np.array([np.inf, 3.4e38, 2.0]),
                                         dtype=np.float64),
        action_space=gym.spaces.Box(-1.0, 1.0, (1,)),
    )
    config = default_config(fake, "custom", centers_per_dim=(2, 2, 3))
    assert config.low == (-1.0, -1.0, 0.0) and config.high == (1.0, 1.0, 2.0)
    assert config.centers_per_dim == (2, 2, 3)
    coach = Coach(config, 3, fake.action_space.low, fake.action_space.high)
    assert coach.config.low == (-1.0, -1.0, 0.0) and coach.config.high == (1.0, 1.0, 2.0)
    assert coach.config.centers_per_dim == (2, 2, 3)
    flat_only = types.SimpleNamespace(observation_space=gym.spaces.Discrete(4), action_space=fake.action_space)
    with pytest.raises(ValueError, match="needs a flat Box of states"):
        default_config(flat_only, "custom")
    image = types.SimpleNamespace(observation_space=gym.spaces.Box(0, 1, (4, 4)), action_space=fake.action_space)
    with pytest.raises(ValueError, match="needs a flat Box of states"):
        default_config(image, "custom")


def test_oracle_teaching_improves_the_pendulum():
    env = gpc.make_env("pendulum")
    learner = gpc.make_learner("coach", env)
    before = gpc.evaluate(env, learner, episodes=5, seed=123)
    teacher = OracleTeacher.for_env("pendulum", env, feedback_rate=0.3, seed=0)
    history = gpc.teach(env, learner, teacher, 5, seed=0)
    after = gpc.evaluate(env, learner, episodes=5, seed=123)
    env.close()
    assert len(history.corrections) > 100 and learner.corrections == len(history.corrections)
    assert after.mean() > before.mean() + 400  # about -1080 untaught, -340 taught


def test_lunar_lander_preset_builds_and_acts():
    env = gpc.make_env("lunarlander")
    learner = gpc.make_learner("coach", env)
    state, _ = env.reset(seed=0)
    assert learner.config.feature_count < 100_000
    assert learner.dictionary_size() == 2 * learner.config.feature_count
    act = learner.act(state)
    assert act.action.shape == (2,) and np.all(np.abs(act.action) <= 1.0)
    update = learner.correct(state, act.action, np.array([1, -1]))
    assert np.all(update.rate == COACH_PRESETS["lunarlander"].constant_rate)
    state, *_ = env.step(learner.act(state).action.astype(np.float32))
    env.close()
