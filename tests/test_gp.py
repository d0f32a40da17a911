import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process import kernels as sk

from gpc.gp import OnlineGP, _solve_lower
from gpc.kernels import Matern, SquaredExponential


def dense_posterior(kernel, noise, X, y, Xs):
    K = kernel(X) + noise**2 * np.eye(len(X))
    Ks = kernel(X, Xs)
    mean = Ks.T @ np.linalg.solve(K, y)
    var = kernel.diag(Xs) - np.einsum("ij,ij->j", Ks, np.linalg.solve(K, Ks))
    return mean, np.sqrt(np.clip(var, 0, None))


def random_session(gp, rng, steps, d, replace_prob=0.4, duplicate_prob=0.1):
    for _ in range(steps):
        x = rng.normal(size=d)
        if len(gp) and rng.random() < duplicate_prob:
            x = gp.inputs[rng.integers(len(gp))] + rng.normal(scale=1e-9, size=d)
        y = rng.normal()
        if len(gp) > 3 and rng.random() < replace_prob:
            gp.replace(int(rng.integers(len(gp))), x, y)
        else:
            gp.add(x, y)


def rel_err(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-12)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), steps=st.integers(50, 300), replace_prob=st.floats(0.0, 0.8))
def test_online_posterior_equals_batch_after_adds_and_replaces(seed, steps, replace_prob):
    rng = np.random.default_rng(seed)
    kernel = Matern(0.5, (0.7, 0.4, 1.2), nu=1.5)
    gp = OnlineGP(kernel, noise=0.05, capacity=8)
    random_session(gp, rng, steps, 3, replace_prob, duplicate_prob=0.0)
    Xs = rng.normal(size=(40, 3))
    mean, std = gp.predict(Xs)
    ref_mean, ref_std = dense_posterior(kernel, 0.05, gp.inputs, gp.targets, Xs)
    assert rel_err(mean, ref_mean) < 1e-8
    assert np.max(np.abs(std - ref_std)) < 1e-8 * kernel.prior_std


@pytest.mark.parametrize("kernel", [SquaredExponential(0.7, (0.3, 1.0)), Matern(0.2, (0.5, 2.0), nu=2.5)])
def test_online_posterior_equals_scikit_learn(kernel):
    rng = np.random.default_rng(7)
    gp = OnlineGP(kernel, noise=0.03)
    random_session(gp, rng, 400, 2, 0.3, 0.0)
    if isinstance(kernel, SquaredExponential):
        sk_kernel = sk.ConstantKernel(kernel.variance, "fixed") * sk.RBF(kernel.lengthscale, "fixed")
    else:
        sk_kernel = sk.ConstantKernel(kernel.variance, "fixed") * sk.Matern(kernel.lengthscale, "fixed", nu=2.5)
    ref = GaussianProcessRegressor(sk_kernel, alpha=0.03**2, optimizer=None).fit(gp.inputs, gp.targets)
    Xs = rng.normal(size=(50, 2))
    ref_mean, ref_std = ref.predict(Xs, return_std=True)
    mean, std = gp.predict(Xs)
    assert rel_err(mean, ref_mean) < 1e-8
    assert np.max(np.abs(std - ref_std)) < 1e-7 * kernel.prior_std


def test_tracked_grid_follows_every_change():
    rng = np.random.default_rng(3)
    kernel = Matern(0.01, (0.7, 0.7, 0.7), nu=0.5)
    gp = OnlineGP(kernel, noise=1e-3, capacity=4)
    grid = gp.track(rng.normal(size=(64, 3)))
    sigma_only = gp.track(rng.normal(size=(32, 3)), with_mean=False)
    for chunk in (1, 7, 150, 450):  # read between changes of every size: replays of one and of many
        random_session(gp, rng, chunk, 3, 0.5, 0.05)
        ref_mean, ref_std = gp.predict(grid.inputs)
        assert rel_err(grid.mean, ref_mean) < 1e-8  # the mean is exact; σ is kept in float32
        np.testing.assert_allclose(grid.std, ref_std, atol=1e-5 * kernel.prior_std)
        np.testing.assert_allclose(sigma_only.std, gp.predict(sigma_only.inputs)[1], atol=1e-5 * kernel.prior_std)


def test_ten_thousand_updates_with_duplicates_stay_finite_and_bounded():
    rng = np.random.default_rng(11)
    kernel = SquaredExponential(0.7, 0.1)
    gp = OnlineGP(kernel, noise=1e-4, capacity=16)
    points = rng.uniform(-1, 1, size=(25, 2))  # few distinct points: nearly everything is a duplicate
    probe = np.vstack([points, rng.uniform(-1, 1, size=(20, 2))])
    for step in range(10_000):
        x = points[rng.integers(len(points))] + (rng.normal(scale=1e-12, size=2) if step % 2 else 0.0)
        y = float(rng.choice([-1.0, 1.0]))
        if len(gp) >= 200:
            gp.replace(gp.nearest(x), x, y)
        else:
            gp.add(x, y)
        if step % 500 == 0:
            mean, std = gp.predict(probe)
            assert np.all(np.isfinite(mean)) and np.all(np.isfinite(std))
            assert np.all(std >= 0) and np.all(std <= kernel.prior_std + 1e-12)
    mean, std = gp.predict(probe)
    assert np.all(np.isfinite(mean)) and np.all((std >= 0) & (std <= kernel.prior_std))


def test_empty_gp_predicts_the_prior():
    kernel = Matern(0.04, 1.0)
    mean, std = OnlineGP(kernel, 0.01).predict(np.zeros((5, 3)))
    np.testing.assert_array_equal(mean, 0.0)
    np.testing.assert_allclose(std, 0.2)


def test_nearest_is_the_largest_kernel_value():
    rng = np.random.default_rng(5)
    kernel = SquaredExponential(1.0, (0.1, 10.0))  # dimension 0 matters far more
    gp = OnlineGP(kernel, 0.01)
    for x in ([0.0, 0.0], [0.05, 2.0], [1.0, 0.0]):
        gp.add(np.array(x), rng.normal())
    assert gp.nearest(np.array([0.04, 0.0])) == 1


def test_replace_moves_the_point_to_the_end():
    kernel = SquaredExponential(1.0, 1.0)
    gp = OnlineGP(kernel, 0.01)
    for i in range(4):
        gp.add(np.array([float(i)]), float(i))
    assert gp.replace(1, np.array([9.0]), 9.0) == 3
    np.testing.assert_array_equal(gp.inputs[:, 0], [0.0, 2.0, 3.0, 9.0])


def test_bad_inputs_are_explained():
    gp = OnlineGP(SquaredExponential(1.0, 1.0), 0.01)
    gp.add(np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="dimension 2"):
        gp.add(np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="finite"):
        gp.add(np.array([np.nan, 0.0]), 0.0)
    with pytest.raises(IndexError, match="out of range"):
        gp.replace(5, np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="positive"):
        OnlineGP(SquaredExponential(1.0, 1.0), 0.0)


def test_set_kernel_refactorises_to_the_new_posterior():
    rng = np.random.default_rng(2)
    gp = OnlineGP(SquaredExponential(1.0, 1.0), 0.05)
    random_session(gp, rng, 100, 2, 0.3, 0.0)
    new_kernel = SquaredExponential(1.0, (0.5, 2.0))
    gp.set_kernel(new_kernel)
    Xs = rng.normal(size=(10, 2))
    ref_mean, ref_std = dense_posterior(new_kernel, 0.05, gp.inputs, gp.targets, Xs)
    mean, std = gp.predict(Xs)
    assert rel_err(mean, ref_mean) < 1e-8 and np.max(np.abs(std - ref_std)) < 1e-8


def test_replace_reuses_the_prediction_at_the_new_point_exactly():
    rng = np.random.default_rng(8)
    kernel = Matern(0.3, (0.5, 1.0), nu=1.5)
    gp = OnlineGP(kernel, 1e-3)
    for _ in range(60):
        gp.add(rng.normal(size=2), rng.normal())
    x = rng.normal(size=2)
    gp.predict_one(x)  # caches L⁻¹k at x, which the replacement then carries through the deletion
    gp.replace(gp.nearest(x), x, 0.7)
    Xs = rng.normal(size=(20, 2))
    ref_mean, ref_std = dense_posterior(kernel, 1e-3, gp.inputs, gp.targets, Xs)
    mean, std = gp.predict(Xs)
    assert rel_err(mean, ref_mean) < 1e-8 and np.max(np.abs(std - ref_std)) < 1e-8


def test_no_subnormal_floats_reach_the_factor_or_the_grids():
    # A narrow squared exponential over a wide input range (the Pendulum human model's case): covariances
    # between far inputs fall below 1e-308, where floats are subnormal and every operation on them is about
    # a hundred times slower. They must not reach the factor, the solves or the grids.
    rng = np.random.default_rng(5)
    kernel = SquaredExponential(0.7, 0.1)
    gp = OnlineGP(kernel, noise=0.07)
    grid = gp.track(rng.uniform(-3, 3, size=(400, 2)), with_mean=False)
    with_mean = gp.track(rng.uniform(-3, 3, size=(100, 2)))
    r2 = np.square(rng.uniform(-3, 3, size=(2000, 2)) / 0.1).sum(axis=1)
    assert np.any((r2 > 1416) & (r2 < 1490)), "the set-up must produce subnormal covariances"
    for _ in range(250):
        gp.add(rng.uniform(-3, 3, size=2), float(rng.choice([-1.0, 1.0])))
    for _ in range(60):
        gp.replace(int(rng.integers(len(gp))), rng.uniform(-3, 3, size=2), 1.0)
    assert np.all(np.isfinite(grid.std)) and np.all(np.isfinite(with_mean.mean))  # both replayed
    f64, f32 = np.finfo(np.float64).tiny, np.finfo(np.float32).tiny
    batch = _solve_lower(gp.factor, kernel(gp.inputs, grid.inputs))  # what predict() uses for many inputs
    for name, array, tiny in (("factor", gp.factor, f64), ("grid", grid._W, f32),
                              ("grid with the mean", with_mean._W, f64), ("batched solve", batch, f64)):
        assert not np.any((array != 0) & (np.abs(array) < tiny)), f"subnormal values in the {name}"
    Xs = grid.inputs
    ref_mean, ref_std = dense_posterior(kernel, 0.07, gp.inputs, gp.targets, Xs)
    mean, std = gp.predict(Xs)
    assert np.max(np.abs(mean - ref_mean)) < 1e-8 and np.max(np.abs(std - ref_std)) < 1e-8
    np.testing.assert_allclose(grid.std, ref_std, atol=1e-5 * kernel.prior_std)
    assert rel_err(with_mean.mean, dense_posterior(kernel, 0.07, gp.inputs, gp.targets, with_mean.inputs)[0]) < 1e-8


def test_capacity_stops_at_the_budget():
    from gpc.kernels import SquaredExponential

    gp = OnlineGP(SquaredExponential(1.0, 0.5), 0.1, capacity=4, max_size=100)
    rng = np.random.default_rng(0)
    for x in rng.uniform(-5, 5, size=(100, 1)):
        gp.add(x, float(x[0]))
    assert gp._L.shape == (100, 100)  # doubling would have reached 128
    unbounded = OnlineGP(SquaredExponential(1.0, 0.5), 0.1, capacity=4)
    for x in rng.uniform(-5, 5, size=(100, 1)):
        unbounded.add(x, float(x[0]))
    assert unbounded._L.shape == (128, 128)


def test_a_copy_fed_the_recorded_changes_equals_the_gp_bit_for_bit():
    """Appends, replacements (with the cached solve), near-duplicates and a kernel change, applied without
    solving, leave the copy's factor, data and tracked grids identical to the original's."""
    rng = np.random.default_rng(3)
    gp = OnlineGP(Matern(1.3, 0.7), 0.05, capacity=4, max_size=400)
    for x in rng.normal(size=(5, 2)):
        gp.add(x, float(rng.normal()))
    copy = OnlineGP.from_data(gp.kernel, gp.noise, gp.inputs, gp.targets, factor=gp.factor,
                              whitened=gp.whitened_targets, max_size=400)
    probe = rng.normal(size=(30, 2))
    grid = copy.track(probe)
    feed = gp.feed()
    random_session(gp, rng, 120, 2)
    gp.set_kernel(Matern(0.9, 0.5))
    random_session(gp, rng, 20, 2)
    changes = feed.drain()
    assert {c[0] for c in changes} == {"add", "del", "kernel"} and feed.drain() == []
    assert max(c[3].size for c in changes if c[0] == "add") < len(gp)  # O(N) numbers per change
    copy.apply(changes)
    np.testing.assert_array_equal(copy.factor, gp.factor)
    np.testing.assert_array_equal(copy.inputs, gp.inputs)
    np.testing.assert_array_equal(copy.whitened_targets, gp.whitened_targets)
    assert copy._L.shape == gp._L.shape
    mean, std = gp.predict(probe)
    np.testing.assert_allclose(grid.mean, mean, atol=1e-9)
    np.testing.assert_allclose(grid.std, std, atol=1e-5)
    feed.close()
    gp.add(rng.normal(size=2), 0.0)
    assert feed.drain() == []


def test_a_recorded_change_for_another_gp_is_refused():
    gp = OnlineGP(Matern(1.0, 1.0), 0.1)
    feed = gp.feed()
    gp.add(np.zeros(2), 1.0)
    gp.add(np.ones(2), 1.0)
    changes = feed.drain()
    with pytest.raises(ValueError, match="applied to one of 0"):
        OnlineGP(Matern(1.0, 1.0), 0.1).apply(changes[1:])


def test_from_data_keeps_its_capacity_within_the_budget():
    X = np.random.default_rng(0).normal(size=(50, 2))
    assert OnlineGP.from_data(Matern(1.0, 1.0), 0.1, X, X[:, 0])._L.shape == (100, 100)
    assert OnlineGP.from_data(Matern(1.0, 1.0), 0.1, X, X[:, 0], max_size=60)._L.shape == (60, 60)
    assert OnlineGP.from_data(Matern(1.0, 1.0), 0.1, X, X[:, 0], max_size=10)._L.shape == (50, 50)


def test_unshare_moves_the_arrays_and_changes_nothing_else():
    """After a fork the loop's GPs move to arrays of their own: the same values, and the same results after."""
    rng = np.random.default_rng(5)
    gp = OnlineGP(SquaredExponential(1.0, 0.6), 0.1, capacity=4, max_size=64)
    twin = OnlineGP(SquaredExponential(1.0, 0.6), 0.1, capacity=4, max_size=64)
    for x in rng.normal(size=(40, 2)):
        gp.add(x, float(x.sum()))
        twin.add(x, float(x.sum()))
    before = gp._L
    gp.unshare()
    assert not np.shares_memory(before, gp._L) and gp._L.shape == before.shape and gp._L.flags.f_contiguous
    np.testing.assert_array_equal(gp._L, before)
    probe = rng.normal(size=(10, 2))
    for g in (gp, twin):  # replacements after the move rotate the moved factor exactly as the original
        random_session(g, np.random.default_rng(9), 60, 2)
    np.testing.assert_array_equal(gp.factor, twin.factor)
    np.testing.assert_array_equal(gp.predict(probe)[1], twin.predict(probe)[1])


def test_a_tracked_grid_follows_the_gp_after_some_of_its_points_move():
    """Points of a σ-only grid (σ_h at a moving action) move between changes; every point stays exact."""
    rng = np.random.default_rng(11)
    gp = OnlineGP(SquaredExponential(1.5, 0.4), 0.1, capacity=4, max_size=60)
    probe = rng.normal(size=(40, 2))
    grid = gp.track(probe, with_mean=False)
    means = gp.track(probe)
    for step in range(120):
        x = rng.normal(size=2)
        if len(gp) >= 60:
            gp.replace(gp.nearest(x), x, float(x.sum()))
        else:
            gp.add(x, float(x.sum()))
        if step % 7 == 0:
            moved = rng.choice(40, size=5, replace=False)
            probe[moved] += rng.normal(scale=0.3, size=(5, 2))
            grid.move(moved, probe[moved])
            means.move(moved, probe[moved])
    mean, std = gp.predict(probe)
    np.testing.assert_array_equal(grid.inputs, probe)
    np.testing.assert_allclose(grid.std, std, atol=1e-5)
    np.testing.assert_allclose(means.std, std, atol=1e-5)
    np.testing.assert_allclose(means.mean, mean, atol=1e-9)


def test_grids_solved_a_block_of_columns_at_a_time_are_exact(monkeypatch):
    """Refreshing and moving solve a few columns at a time (bounded temporaries): the same posterior."""
    import gpc.gp

    monkeypatch.setattr(gpc.gp, "_BLOCK_BYTES", 8 * 50 * 3)  # blocks of 3 columns at 50 points
    rng = np.random.default_rng(5)
    gp = OnlineGP(Matern(1.0, 0.6, nu=1.5), 0.05)
    for _ in range(50):
        gp.add(rng.normal(size=2), float(rng.normal()))
    probe = rng.normal(size=(20, 2))
    grid = gp.track(probe)  # a refresh: every column solved from the factor
    gp.replace(3, rng.normal(size=2), 0.5)  # then slots no longer follow the GP's order
    moved = np.array([0, 4, 5, 11, 19])
    probe[moved] += 0.2
    grid.move(moved, probe[moved])
    mean, std = gp.predict(probe)
    np.testing.assert_allclose(grid.std, std, atol=1e-6)
    np.testing.assert_allclose(grid.mean, mean, atol=1e-9)
    gp.set_kernel(Matern(1.0, 0.4, nu=1.5))  # and a refresh for a new kernel
    gp.add(rng.normal(size=2), 0.1)
    mean, std = gp.predict(probe)
    np.testing.assert_allclose(grid.std, std, atol=1e-6)
    np.testing.assert_allclose(grid.mean, mean, atol=1e-9)


def forked_follower(gp):
    """The copy of a shared GP that a forked process holds, made in this process: its own data, the same factor."""
    import copy

    follower = copy.copy(gp)
    follower._X, follower._y, follower._beta = gp._X.copy(), gp._y.copy(), gp._beta.copy()
    follower._grids, follower._cache = [], None
    follower.follow()
    return follower


def test_a_follower_of_a_shared_factor_keeps_up_from_the_changes_alone():
    """A GP whose factor is shared, and a copy that follows it: fed the recorded changes (appends, replacements,
    a kernel change), the copy's data and β equal the GP's bit for bit, its grids are exact, and it never wrote
    the factor (it has none of its own)."""
    rng = np.random.default_rng(8)
    gp = OnlineGP(Matern(1.3, 0.7), 0.05, capacity=4, max_size=90)
    for x in rng.normal(size=(20, 2)):
        gp.add(x, float(rng.normal()))
    assert gp.share() and gp._L.shape == (90, 90)
    follower = forked_follower(gp)
    assert np.shares_memory(follower._L, gp._L)
    probe = rng.normal(size=(25, 2))
    means, sigmas = follower.track(probe), follower.track(probe, with_mean=False)
    feed = gp.feed()
    for step in range(150):
        x = rng.normal(size=2)
        if len(gp) >= 90:
            gp.replace(gp.nearest(x), x, float(rng.normal()))
        else:
            gp.add(x, float(rng.normal()))
        if step == 100:
            gp.set_kernel(Matern(0.9, 0.5))
        if step % 9 == 0:  # read the grids between changes, as the maps do
            follower.apply(feed.drain())
            assert means.complete() and sigmas.complete()
    follower.apply(feed.drain())
    assert len(follower) == len(gp) == 90 and follower._version == gp._version
    np.testing.assert_array_equal(follower.inputs, gp.inputs)
    np.testing.assert_array_equal(follower.targets, gp.targets)
    np.testing.assert_array_equal(follower.whitened_targets, gp.whitened_targets)
    mean, std = gp.predict(probe)
    assert means.complete()
    np.testing.assert_allclose(means.mean, mean, atol=1e-9)
    np.testing.assert_allclose(means.std, std, atol=1e-9)
    np.testing.assert_allclose(sigmas.std, std, atol=1e-5)
    with pytest.raises(RuntimeError, match="only through apply"):
        follower.remove(0)


def test_a_follower_reads_the_shared_factor_only_at_its_own_version():
    """Columns are solved afresh only while the factor is at the follower's version and no change is under way;
    a grid that could not be solved is incomplete until it can, and a move keeps the points it could not solve."""
    rng = np.random.default_rng(4)
    gp = OnlineGP(SquaredExponential(1.0, 0.8), 0.1, max_size=50)
    for x in rng.normal(size=(30, 2)):
        gp.add(x, float(rng.normal()))
    gp.share()
    follower = forked_follower(gp)
    feed = gp.feed()
    gp.add(rng.normal(size=2), 0.3)  # the factor is one change ahead of the follower
    probe = rng.normal(size=(12, 2))
    grid = follower.track(probe, with_mean=False)
    assert not grid.complete()
    follower.apply(feed.drain())
    assert grid.complete()
    np.testing.assert_allclose(grid.std, gp.predict(probe)[1], atol=1e-5)
    gp._shared.header[0] += 1  # a change under way
    moved = grid.move(np.array([1, 5]), probe[[1, 5]] + 0.5)
    assert moved.size == 0 and np.array_equal(grid.inputs, probe)
    gp._shared.header[0] += 1
    moved = grid.move(np.array([1, 5]), probe[[1, 5]] + 0.5)
    assert list(moved) == [1, 5]
    probe[[1, 5]] += 0.5
    np.testing.assert_allclose(grid.std, gp.predict(probe)[1], atol=1e-5)
    gp.unshare()  # the owner stops sharing: a follower can read no more
    assert not follower.track(probe).complete()


def test_a_grid_kept_on_a_subset_of_its_inputs_stays_exact():
    rng = np.random.default_rng(2)
    gp = OnlineGP(Matern(1.0, 0.6), 0.05, max_size=40)
    for x in rng.normal(size=(30, 2)):
        gp.add(x, float(rng.normal()))
    probe = rng.normal(size=(16, 2))
    grid = gp.track(probe)
    grid.keep(np.arange(0, 16, 2))
    for x in rng.normal(size=(20, 2)):
        gp.replace(gp.nearest(x), x, float(rng.normal())) if len(gp) >= 40 else gp.add(x, 1.0)
    mean, std = gp.predict(probe[::2])
    np.testing.assert_allclose(grid.mean, mean, atol=1e-9)
    np.testing.assert_allclose(grid.std, std, atol=1e-9)
    assert grid.nbytes == len(gp) * 8 * 8


def test_a_followers_blocks_shrink_until_they_fit_between_the_factors_changes(monkeypatch):
    """While the owner changes the factor during every solve of a block, the block halves; solved blocks double it
    back, and the grid is complete and exact once the blocks fit."""
    import gpc.gp

    rng = np.random.default_rng(6)
    gp = OnlineGP(Matern(1.0, 0.8), 0.1, max_size=40)
    for x in rng.normal(size=(30, 2)):
        gp.add(x, float(rng.normal()))
    gp.share()
    follower = forked_follower(gp)
    monkeypatch.setattr(gpc.gp, "_BLOCK_BYTES", 8 * 30 * 16)  # 16 columns a block at 30 points
    solve, busy = gpc.gp._solve_lower, [3]

    def interrupted(L, B):  # the owner changes the factor (and changes it back) while each of 3 blocks is solved
        if busy[0]:
            busy[0] -= 1
            gp._shared.header[0] += 2
        return solve(L, B)

    monkeypatch.setattr(gpc.gp, "_solve_lower", interrupted)
    probe = rng.normal(size=(40, 2))
    grid = follower.track(probe)
    assert not grid.complete() and not grid.complete() and grid._block == 2  # 16 → 8 → 4 → 2 columns
    assert grid.complete() and grid._block == 16
    mean, std = gp.predict(probe)
    np.testing.assert_allclose(grid.mean, mean, atol=1e-9)
    np.testing.assert_allclose(grid.std, std, atol=1e-9)


def test_a_follower_reads_a_snapshot_of_small_factors_until_its_first_change():
    """share(snapshot=True) leaves the factor as it was to the fork's copy: its grids are built from it although the
    owner changed the factor since; its first change drops the snapshot, and it reads the shared factor after."""
    rng = np.random.default_rng(12)
    gp = OnlineGP(Matern(1.0, 0.7), 0.05, max_size=60)
    for x in rng.normal(size=(30, 2)):
        gp.add(x, float(rng.normal()))
    before = gp.predict(probe := rng.normal(size=(10, 2)))
    gp.share(snapshot=True)
    follower = forked_follower(gp)
    gp.release()
    assert gp._snapshot is None and follower._snapshot is not None
    feed = gp.feed()
    gp.replace(4, rng.normal(size=2), 0.2)  # the owner moves on before the copy builds its grid
    grid = follower.track(probe)
    assert grid.complete()
    np.testing.assert_allclose(grid.mean, before[0], atol=1e-9)
    follower.apply(feed.drain())
    assert follower._snapshot is None or follower._readable_factor() is follower._L
    np.testing.assert_allclose(grid.mean, gp.predict(probe)[0], atol=1e-9)
    assert follower.track(probe).complete()  # from the shared factor, at the follower's version


def test_a_shared_factor_gives_the_bits_an_unshared_one_gives():
    """scipy hands LAPACK a whole factor as it is and a corner of a larger one transposed, which round differently;
    a shared factor is always a corner of its budget's room, and must still refactorise to the unshared bits,
    at N = capacity too."""
    rng = np.random.default_rng(3)
    gps = [OnlineGP(SquaredExponential(0.7, 2.0), 0.1, capacity=64, max_size=500) for _ in range(2)]
    gps[1].share()
    probe = rng.normal(size=(20, 3))
    for _ in range(130):  # through capacities 64 and 128, a new kernel at every size
        x, y = rng.normal(size=3), float(rng.normal())
        for gp in gps:
            gp.add(x, y)
            gp.set_kernel(SquaredExponential(0.7, 2.0 + 1e-3 * len(gp)))
        np.testing.assert_array_equal(gps[1].whitened_targets, gps[0].whitened_targets, err_msg=f"N = {len(gp)}")
        if len(gp) in (63, 64, 65, 128):
            np.testing.assert_array_equal(gps[1].predict(probe)[1], gps[0].predict(probe)[1])
    assert gps[0]._cap == gps[1]._cap == 256 and gps[1]._L.shape == (500, 500)
    np.testing.assert_array_equal(gps[1].factor, gps[0].factor)
