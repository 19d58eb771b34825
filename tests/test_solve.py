"""The compressed residual: for any normal equations, J~^T J~ = J^T J, J~^T r~ = J^T r and
|r~|^2 = |r|^2 over the free parameters, by its Cholesky factor where J^T J is well
conditioned and by its eigen-decomposition where it is not."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phongfit import _data
from phongfit._solve import Bounds, _compress

P = 6  # parameters; the last is known


def _data_with(p=P):
    free = (True,) * (p - 1) + (False,)
    return _data.ModelData(None, jnp.zeros((1, 1, 3)), jnp.ones((1, 1, 1)), jnp.ones((1, 1)),
                           jnp.zeros((1, 1), jnp.int32), jnp.ones((1, 1)), jnp.zeros(p), free)


def _compressed(jacobian, residual, theta):
    """`(r~, J~, the free J^T J, the free J^T r, |r|^2)` for the dense residual
    `residual + jacobian @ (phi - phi0)`, as `_compress` sees it in the solver's coordinate
    `theta` (softplus onto [0, inf))."""
    data = _data_with(jacobian.shape[1])
    bounds = Bounds((0.0,) * jacobian.shape[1], (False,) * jacobian.shape[1])

    def normal_fn(phi, data):
        return jacobian.T @ jacobian, jacobian.T @ residual, residual @ residual

    out, jac, _, _, ssr = jax.jit(lambda t: _compress(t, data, normal_fn, bounds))(theta)
    slope = jax.nn.sigmoid(theta)
    free = slice(0, jacobian.shape[1] - 1)
    jtj = (jacobian.T @ jacobian)[free, free] * np.outer(slope, slope)
    return (np.asarray(out), np.asarray(jac), jtj, (jacobian.T @ residual)[free] * slope,
            float(ssr))


def _check(out, jac, jtj, jtr, ssr, rtol):
    scale = np.max(np.abs(jtj))
    np.testing.assert_allclose(jac.T @ jac, jtj, atol=rtol * scale)
    np.testing.assert_allclose(jac.T @ out[:-1], jtr, atol=rtol * np.max(np.abs(jtr)))
    np.testing.assert_allclose(out @ out, ssr, rtol=rtol)


def test_a_well_conditioned_problem_is_compressed_by_its_cholesky_factor():
    rng = np.random.default_rng(0)
    jacobian, residual = rng.normal(size=(40, P)), rng.normal(size=40)
    theta = jnp.asarray(rng.normal(size=P - 1))
    out, jac, jtj, jtr, ssr = _compressed(jacobian, residual, theta)
    _check(out, jac, jtj, jtr, ssr, 1e-12)
    assert np.all(np.tril(jac, -1) == 0), "not the Cholesky path: J~ is not triangular"


def test_a_parameter_flat_at_its_bound_is_left_out_and_the_rest_still_factored():
    """A start that puts a parameter deep in the softplus's flat end: its column of J is
    ~1e-90 of the others, below the cut-off even after the Jacobi scaling."""
    rng = np.random.default_rng(1)
    jacobian, residual = rng.normal(size=(40, P)), rng.normal(size=40)
    theta = jnp.asarray(rng.normal(size=P - 1)).at[2].set(-210.0)
    out, jac, jtj, jtr, ssr = _compressed(jacobian, residual, theta)
    assert np.all(jac[2] == 0) and out[2] == 0, "the flat parameter is not left out"
    live = np.arange(P - 1) != 2
    _check(np.concatenate([out[:-1][live], out[-1:]]), jac[np.ix_(live, live)],
           jtj[np.ix_(live, live)], jtr[live], ssr, 1e-12)
    assert np.all(np.tril(jac, -1) == 0), "not the Cholesky path: J~ is not triangular"


@pytest.mark.parametrize("kind", ["collinear", "singular"])
def test_an_ill_conditioned_problem_falls_back_to_the_eigen_decomposition(kind):
    """Two columns that are (nearly) the same: the Cholesky factor has a pivot below the
    cut-off (or none), and the eigen-decomposition keeps what the data resolve."""
    rng = np.random.default_rng(2)
    jacobian, residual = rng.normal(size=(40, P)), rng.normal(size=40)
    jacobian[:, 1] = jacobian[:, 0] * (1 + (1e-9 if kind == "collinear" else 0))
    theta = jnp.zeros(P - 1)
    out, jac, jtj, jtr, ssr = _compressed(jacobian, residual, theta)
    assert np.any(np.tril(jac, -1) != 0), "the Cholesky factor was kept"
    _check(out, jac, jtj, jtr, ssr, 1e-9)


def test_a_solve_makes_one_pass_over_the_pixels_per_evaluation():
    """The pass at the start that the solver's scaling reads serves its first evaluation
    too (`First`), and the J^T J and |r|^2 it reports at its answer are those the solver
    kept from evaluating it: passes (calls of the normal equations) = evaluations, not one
    or two more; the solve still reaches the optimum, and what it reports there is what a
    pass there gives."""
    import lineax as lx
    import optimistix as optx

    from phongfit._solve import solve_normals

    times = jnp.linspace(0, 3, 30)
    truth = jnp.array([2.0, 1.3, 0.5, 0.7])

    def model(phi):
        return phi[0] * jnp.exp(-phi[1] * times) + phi[2] + phi[3] * jnp.sin(times)

    observed = model(truth)
    passes, evaluations = [], []

    def normal_fn(phi, data):
        jax.debug.callback(lambda: passes.append(1))
        r, jac = model(phi) - observed, jax.jacfwd(model)(phi)
        return jac.T @ jac, jac.T @ r, r @ r

    data = _data.ModelData(None, jnp.ones((1, 30, 1)), jnp.ones((1, 30, 1)),
                           jnp.ones((1, 1)), jnp.zeros((1, 1), jnp.int32), jnp.ones((1, 1)),
                           jnp.zeros(4), (True,) * 4)
    solver = optx.LevenbergMarquardt(1e-10, 1e-12, linear_solver=lx.QR())
    bounds = Bounds((0.0,) * 4, (False,) * 4)
    start = jnp.array([1.0, 0.5, 0.2, 0.3])
    phi, _, steps, (jtj, jtr, ssr) = jax.jit(lambda p: solve_normals(
        p, data, solver, max_steps=100, normal_fn=normal_fn,
        callback=lambda ssr: evaluations.append(1), bounds=bounds))(start)
    jax.effects_barrier()
    assert int(steps) > 3 and len(evaluations) > 3, (steps, evaluations)
    assert len(passes) == len(evaluations), (len(passes), len(evaluations))
    np.testing.assert_allclose(phi, truth, rtol=1e-8)
    there = normal_fn(phi, data)
    np.testing.assert_allclose(jtj, there[0], rtol=1e-14)
    np.testing.assert_allclose(ssr, there[2], rtol=1e-14, atol=1e-30)
    # J^T r at the optimum is the rounding of r alone; compare it short of the optimum
    np.testing.assert_allclose(jtr, there[1], atol=1e-13)
    for short in (0, 2):
        phi, _, _, normals = jax.jit(lambda p: solve_normals(
            p, data, solver, max_steps=short, normal_fn=normal_fn, bounds=bounds))(start)
        for got, want in zip(normals, normal_fn(phi, data)):
            np.testing.assert_allclose(got, want, rtol=1e-12)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_a_unit_range_entry_at_its_bound_maps_to_a_finite_coordinate_near_it(dtype):
    """The logistic map rounds to exactly 0 or 1 (in float32 already at theta ~ 17): a start
    there (the race's winner with a colour channel at 1) maps back to a finite coordinate
    that the map takes to within its precision of the bound, not to inf (whose solve is
    nan)."""
    from phongfit._solve import to_physical, to_unconstrained

    data = _data.ModelData(None, jnp.zeros((1, 1, 3), dtype), jnp.ones((1, 1, 1), dtype),
                           jnp.ones((1, 1)), jnp.zeros((1, 1), jnp.int32),
                           jnp.ones((1, 1)), jnp.zeros(3, dtype), (True, True, False))
    bounds = Bounds((0.0,) * 3, (True,) * 3)
    phi = jnp.asarray([1.0, 0.0, 0.5], dtype)
    theta = to_unconstrained(phi, data, bounds)
    assert theta.dtype == dtype and bool(jnp.all(jnp.isfinite(theta)))
    back = np.asarray(to_physical(theta, data, bounds), float)
    eps = float(jnp.finfo(dtype).eps)
    assert 1 - back[0] <= 2 * max(eps, 1e-12) and 0 < back[1] <= 2e-12
