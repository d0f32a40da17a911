import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.gaussian_process import kernels as sk

from gpc.kernels import Matern, SquaredExponential


def _inputs(seed, n=20, m=15, d=3):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, d)), rng.normal(size=(m, d))


@pytest.mark.parametrize("nu", [0.5, 1.5, 2.5, 0.8, 3.7])
def test_matern_equals_scikit_learn(nu):
    X, Y = _inputs(1)
    ls = np.array([0.4, 1.3, 2.0])
    ours = Matern(0.7, ls, nu=nu)(X, Y)
    theirs = (sk.ConstantKernel(0.7) * sk.Matern(length_scale=ls, nu=nu))(X, Y)
    np.testing.assert_allclose(ours, theirs, rtol=1e-10, atol=1e-14)


def test_squared_exponential_equals_scikit_learn():
    X, Y = _inputs(2)
    ls = np.array([0.3, 1.0, 5.0])
    ours = SquaredExponential(2.5, ls)(X, Y)
    theirs = (sk.ConstantKernel(2.5) * sk.RBF(length_scale=ls))(X, Y)
    np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-15)


def test_general_nu_matches_closed_forms_near_them():
    X, Y = _inputs(3)
    for nu in (0.5, 1.5, 2.5):
        closed = Matern(1.0, 0.8, nu=nu)(X, Y)
        general = Matern(1.0, 0.8, nu=nu + 1e-9)(X, Y)
        np.testing.assert_allclose(general, closed, rtol=1e-6, atol=1e-9)


def test_diag_is_the_variance_and_k_of_x_with_itself():
    X, _ = _inputs(4)
    for kernel in (SquaredExponential(0.3, 0.5), Matern(0.3, (0.5, 1, 2), nu=1.5), Matern(0.3, 0.5, nu=0.9)):
        np.testing.assert_allclose(kernel.diag(X), np.diag(kernel(X)), rtol=1e-12)
        np.testing.assert_allclose(kernel.diag(X), 0.3)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    nu=st.sampled_from([0.5, 1.5, 2.5, 1.1]),
    ls=st.floats(0.05, 5.0),
)
def test_kernels_are_symmetric_and_positive_semidefinite(seed, nu, ls):
    X, _ = _inputs(seed, n=30)
    for kernel in (SquaredExponential(1.0, ls), Matern(1.0, ls, nu=nu)):
        K = kernel(X)
        np.testing.assert_allclose(K, K.T, atol=1e-14)
        assert np.linalg.eigvalsh(K).min() > -1e-9 * K.shape[0]


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: SquaredExponential(-1.0, 1.0), "variance"),
        (lambda: SquaredExponential(1.0, (1.0, 0.0)), "length-scales"),
        (lambda: Matern(1.0, 1.0, nu=0.0), "nu"),
    ],
)
def test_bad_hyper_parameters_are_refused(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_dimension_mismatch_is_explained():
    with pytest.raises(ValueError, match="length-scales"):
        SquaredExponential(1.0, (1.0, 2.0))(np.zeros((2, 3)), np.zeros((2, 3)))
