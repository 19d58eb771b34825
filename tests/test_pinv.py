"""The starts' pseudo-inverse of Gram matrices (`phongfit._start.psd_pinv`): by the Cholesky
factor where that provably cuts nothing, by the eigen-decomposition where it may; either way
the pseudo-inverse without the directions of eigenvalue at most 1e3 rounding units of the
largest, after Jacobi scaling."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phongfit._start import _by_factor, _eigh_pinv, _scaled_pinv, psd_pinv

EPS = np.finfo(np.float64).eps


def _with_values(values, seed=0):
    """A symmetric matrix of the given eigenvalues, in random directions."""
    turn, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((len(values),) * 2))
    return (turn * np.asarray(values)) @ turn.T


def _reference(matrix):
    """numpy's pseudo-inverse with the same cut-off, relative to the largest eigenvalue."""
    return np.linalg.pinv(matrix, rcond=1e3 * EPS, hermitian=True)


@pytest.mark.parametrize("values, by_factor", [
    (np.geomspace(1.0, 1e-6, 12), True),  # well conditioned
    (np.r_[np.geomspace(1.0, 1e-3, 11), 0.0], False),  # singular
    (np.r_[np.geomspace(1.0, 1e-3, 11), 1e-14], False),  # below the cut, though definite
])
def test_the_pseudo_inverse_cuts_what_the_eigen_decomposition_cuts(values, by_factor):
    matrix = _with_values(values)
    assert bool(jax.jit(_by_factor)(jnp.asarray(matrix))[1]) == by_factor
    got = np.asarray(jax.jit(_scaled_pinv)(jnp.asarray(matrix)))
    expected = _reference(matrix)
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-8 * np.abs(expected).max())


def test_a_feature_no_pixel_sees_gets_zero():
    matrix = _with_values(np.geomspace(1.0, 1e-4, 6))
    matrix = np.pad(matrix, ((0, 1), (0, 1)))  # a seventh feature, all zero
    assert bool(jax.jit(_by_factor)(jnp.asarray(matrix))[1])  # the factor, without it
    got = np.asarray(jax.jit(_scaled_pinv)(jnp.asarray(matrix)))
    assert np.all(got[-1] == 0) and np.all(got[:, -1] == 0)
    np.testing.assert_allclose(got, _reference(matrix), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(got, np.asarray(_eigh_pinv(jnp.asarray(matrix))), rtol=1e-8,
                               atol=1e-12)


def test_gram_matrices_per_channel_are_scaled_and_inverted():
    """Three channels' Gram matrices whose features differ in scale by 1e6: the scaled
    pseudo-inverse is the inverse here (each is well conditioned once scaled)."""
    rng = np.random.default_rng(1)
    grams = []
    for _ in range(3):
        features = rng.standard_normal((40, 5)) * np.array([1.0, 1e3, 1e-3, 1.0, 10.0])
        grams.append(features.T @ features)
    grams = np.stack(grams)
    got = np.asarray(jax.jit(psd_pinv)(jnp.asarray(grams)))
    np.testing.assert_allclose(got, np.linalg.inv(grams), rtol=1e-9)


def test_in_float32_too():
    """(Where the factor's test cannot hold, float32, the eigen-decomposition alone.)"""
    rng = np.random.default_rng(1)
    features = rng.standard_normal((3, 40, 5))
    grams = np.einsum("cpa,cpb->cab", features, features)
    got = np.asarray(jax.jit(psd_pinv)(jnp.asarray(grams, jnp.float32)))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, np.linalg.inv(grams), rtol=1e-4,
                               atol=1e-5 * np.abs(np.linalg.inv(grams)).max())
