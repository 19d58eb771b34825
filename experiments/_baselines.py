"""Baselines the experiments compare phongfit with: the same model in NumPy for
`scipy.optimize.least_squares`; the same model in JAX on the same pixels (`JaxProblem`) for
the solvers a JAX user would reach for (optimistix's Levenberg-Marquardt on the dense
residual, jaxopt's, and Adam, as differentiable-rendering tutorials fit materials); and an
Adam loop on phongfit's JAX renderer over the whole image."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

import phongfit as pf
from phongfit._params import from_vector, to_vector


class NumpyProblem:
    """Residuals and their exact Jacobian, in NumPy, for one all-lights-on image, with Ia and
    IL[0] known (the experiments' setting). Unknowns: ra, rd, rs, h, IL[1:]."""

    def __init__(self, scene, image, known):
        geometry = pf.shading_geometry(scene)
        valid = np.asarray(geometry.valid)
        self.d, self.w, self.lb = (np.asarray(a, np.float64)[valid] for a in
                                   (geometry.diffuse, geometry.spec_weight, geometry.log_base))
        self.y = np.asarray(image, np.float64).reshape(-1, 3)[np.asarray(geometry.index)[valid]]
        self.ia, self.il0 = np.asarray(known["Ia"], float), np.asarray(known["IL"][0], float)
        self.num_lights = self.d.shape[1]

    @property
    def size(self) -> int:
        return 10 + 3 * (self.num_lights - 1)

    def unpack(self, x):
        il = np.vstack([self.il0, x[10:].reshape(-1, 3)])
        return x[0:3], x[3:6], x[6:9], x[9], il

    def residual(self, x):
        ra, rd, rs, h, il = self.unpack(x)
        spec = self.w * np.exp(h * self.lb)
        return (self.ia * ra + rd * (self.d @ il) + rs * (spec @ il) - self.y).ravel()

    def jacobian(self, x):
        ra, rd, rs, h, il = self.unpack(x)
        spec = self.w * np.exp(h * self.lb)
        n = self.y.shape[0]
        jac = np.zeros((n, 3, x.size))
        for c in range(3):
            jac[:, c, c] = self.ia[c]
            jac[:, c, 3 + c] = self.d @ il[:, c]
            jac[:, c, 6 + c] = spec @ il[:, c]
            jac[:, c, 9] = rs[c] * ((spec * self.lb) @ il[:, c])
            for k in range(1, self.num_lights):
                jac[:, c, 10 + 3 * (k - 1) + c] = rd[c] * self.d[:, k] + rs[c] * spec[:, k]
        return jac.reshape(n * 3, x.size)

    def generic_guess(self):
        return np.array([0.5] * 9 + [10.0] + [1.0] * (3 * (self.num_lights - 1)))

    def solve(self, x0=None, jac="2-point"):
        lower = np.zeros(self.size)
        lower[9] = 1.0
        jac = self.jacobian if jac == "exact" else jac
        return scipy.optimize.least_squares(self.residual, self.generic_guess() if x0 is None
                                            else x0, jac=jac, method="trf",
                                            bounds=(lower, np.inf), xtol=1e-12, ftol=1e-12)


class JaxProblem:
    """`NumpyProblem`'s residual in JAX, on the same pixels and the same unknowns: what a
    user who writes the dense residual and hands it to a generic solver runs."""

    def __init__(self, problem: NumpyProblem):
        self.size = problem.size
        self.arrays = tuple(jnp.asarray(a) for a in (problem.d, problem.w, problem.lb,
                                                      problem.y, problem.ia, problem.il0))

    @staticmethod
    def residual(x, arrays):
        d, w, lb, y, ia, il0 = arrays
        il = jnp.vstack([il0, x[10:].reshape(-1, 3)])
        spec = w * jnp.exp(x[9] * lb)
        return (ia * x[0:3] + x[3:6] * (d @ il) + x[6:9] * (spec @ il) - y).ravel()

    def optimistix(self, x0, rtol=1e-10, atol=1e-12):
        """optimistix's Levenberg-Marquardt on the dense residual (its Jacobian by JAX, the
        linear solves by QR): `(x, steps)`."""
        return _optimistix_lm(jnp.asarray(x0), self.arrays, rtol, atol)

    def jaxopt(self, x0, tol=1e-12):
        """jaxopt's LevenbergMarquardt (None if jaxopt does not install or import)."""
        try:
            import jaxopt
        except Exception:
            return None
        solver = jaxopt.LevenbergMarquardt(self.residual, tol=tol, xtol=tol, gtol=tol,
                                           maxiter=1000, jit=True)
        run = jax.jit(lambda x, a: solver.run(x, a))
        return lambda: run(jnp.asarray(x0), self.arrays)

    def adam(self, x0, learning_rate, steps):
        """Adam on the mean squared residual, in log-parameters (h = 1 + exp(u)), from
        `x0`, with a cosine decay of the rate to 0: the final x."""
        u0 = jnp.log(jnp.asarray(x0).at[9].add(-1))
        return _adam_dense(u0, self.arrays, learning_rate, steps)


@functools.partial(jax.jit, static_argnames=("rtol", "atol"))
def _optimistix_lm(x0, arrays, rtol, atol):
    import optimistix as optx

    solution = optx.least_squares(lambda x, a: JaxProblem.residual(x, a),
                                  optx.LevenbergMarquardt(rtol=rtol, atol=atol), x0,
                                  args=arrays, max_steps=1000, throw=False)
    return solution.value, solution.stats["num_steps"]


def _adam_update(state, g, i, rate):
    """One Adam step (beta1 0.9, beta2 0.999) of `state` `(u, m, v)` with gradient `g` at
    step `i` (from 0) and learning rate `rate`."""
    u, m, v = state
    m = 0.9 * m + 0.1 * g
    v = 0.999 * v + 0.001 * g**2
    mh, vh = m / (1 - 0.9 ** (i + 1)), v / (1 - 0.999 ** (i + 1))
    return u - rate * mh / (jnp.sqrt(vh) + 1e-12), m, v


@functools.partial(jax.jit, static_argnames="steps")
def _adam_dense(u0, arrays, learning_rate, steps):
    def loss(u):
        x = jnp.exp(u).at[9].add(1)
        return jnp.mean(JaxProblem.residual(x, arrays) ** 2)

    grad = jax.grad(loss)

    def step(state, i):
        rate = learning_rate * 0.5 * (1 + jnp.cos(jnp.pi * i / steps))
        return _adam_update(state, grad(state[0]), i, rate), None

    (u, _, _), _ = jax.lax.scan(step, (u0, jnp.zeros_like(u0), jnp.zeros_like(u0)),
                                jnp.arange(steps))
    return jnp.exp(u).at[9].add(1)


def adam_fit(scene, image, known, *, learning_rate=0.03, steps=3000):
    """Adam on log-parameters (h = 1 + exp(u)), from the generic guess; returns the RMS
    residual after every 100 steps and the final parameters."""
    num_lights = scene.num_lights
    mask = jnp.asarray(scene.gbuffer.mask)[..., None]
    target = jnp.asarray(image)
    fixed = to_vector(pf.PhongParams(0.5, 0.5, 0.5, 10.0, known["Ia"],
                                     [known["IL"][0]] + [1.0] * (num_lights - 1)))
    free = np.ones(fixed.size, bool)
    free[10:16] = False
    u0 = jnp.log(jnp.where(jnp.arange(fixed.size) == 9, fixed - 1, fixed))[free]
    return _adam(scene, target, mask, fixed, u0, jnp.asarray(np.flatnonzero(free)),
                 learning_rate, steps)


@jax.jit
def _loss(u, scene, target, mask, fixed, free):
    values = jnp.exp(u)
    values = jnp.where(free == 9, 1 + values, values)
    vector = fixed.at[free].set(values)
    residual = (pf._render._render.__wrapped__(pf.get_model("phong"), from_vector(vector),
                                               scene, jnp.ones(scene.num_lights))
                - target) * mask
    return jnp.sum(residual**2) / jnp.sum(mask * jnp.ones(3))


@functools.partial(jax.jit, static_argnames="steps")
def _adam_run(u, scene, target, mask, fixed, free, learning_rate, steps):
    grad = jax.value_and_grad(_loss)

    def step(state, i):
        loss, g = grad(state[0], scene, target, mask, fixed, free)
        return _adam_update(state, g, i, learning_rate), loss

    (u, _, _), losses = jax.lax.scan(step, (u, jnp.zeros_like(u), jnp.zeros_like(u)),
                                     jnp.arange(steps))
    return u, losses


def _adam(scene, target, mask, fixed, u0, free, learning_rate, steps):
    u, losses = _adam_run(u0, scene, target, mask, fixed, free, learning_rate, steps)
    return np.sqrt(np.asarray(losses)), float(np.sqrt(_loss(u, scene, target, mask, fixed,
                                                            free)))
