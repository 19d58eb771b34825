"""Settling a parameter at a bound of its range (`phongfit.fitting._bounds`): fixed there
where the data want it there or past it, and solved for where its optimum lies inside the
range near the bound."""

import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from helpers import scene

import phongfit as pf
from phongfit._solve import Solved, default_tolerances, make_solver
from phongfit.fitting import _bounds
from phongfit.fitting._observe import as_images, lights_per_image
from phongfit.fitting._views import fit_data
from phongfit.models import NormalEquations, get_model

LIGHTS = [[1.0, 1.0, 1.0], [0.8, 0.8, 0.8], [0.6, 0.6, 0.6]]

def _data(metallic):
    """A GGX material of `metallic` on a 10² sphere, one image per light, noise-free, Ia
    known: `(model, data, truth vector)`."""
    sc = scene(size=10)
    truth = pf.GGXParams([0.8, 0.5, 0.3], 0.4, metallic, [0.1, 0.1, 0.1], 0.3, LIGHTS)
    images = [np.nan_to_num(np.asarray(pf.render(truth, sc, lights=[k], model="ggx")))
              for k in range(3)]
    spec = get_model("ggx")
    values, free = spec.parse_known({"Ia": 0.3}, 3)
    data = fit_data(spec, sc, as_images(images, sc.gbuffer.shape),
                    lights_per_image([[0], [1], [2]], 3, 3), values, free, None, None,
                    spec.ties({"Ia": 0.3}, 3))[0]
    return spec, data, np.asarray(spec.to_vector(truth))


def _settle(spec, data, stopped, solver="lm"):
    """`settle_bounds` on a solve that ended at `stopped` (64 steps at most)."""
    jtj, _, ssr = NormalEquations(spec)(stopped, data)
    rtol, atol = default_tolerances(data.observed.dtype)
    solved = Solved(stopped, stopped, None, jnp.asarray(1), jtj, ssr)
    return _bounds.settle_bounds(spec, solved, data,
                                 make_solver(solver, rtol, atol, polish=True), rtol, 64)


@pytest.mark.parametrize("metallic, settled", [(2e-4, 2e-4), (0.0, 0.0)])
def test_a_solve_stopped_at_a_bound_settles_at_the_optimum(metallic, settled):
    """A solve that ended with metallic at 1e-9 (where the bound stop, or a crawl, leaves
    it), the rest at the truth: with the optimum at 2e-4, inside the range, the check at the
    bound finds it and the fit goes on to it (the bound is not kept); with the optimum at
    0, the bound is kept and said."""
    spec, data, truth = _data(metallic)
    where = spec.index("metallic", 3)
    stopped = jnp.asarray(truth).at[where].set(1e-9)
    out, kept, sentences, _ = _settle(spec, data, stopped)
    np.testing.assert_allclose(np.asarray(out.phi), truth, rtol=1e-6, atol=1e-9)
    assert float(out.phi[where]) == pytest.approx(settled, rel=1e-6, abs=1e-12)
    assert bool(sentences) == (settled == 0.0), sentences


def test_an_intensity_held_at_0_is_released_and_metallic_stays_at_its_bound():
    """A solve that ended with a light's blue intensity at softplus's floor (1e-12, where
    the start's linear solve put it and no step moves it: experiment 10's GGX seed 599) and
    metallic at 1e-9, the rest at the truth: the check at the bound takes the intensity
    back to its optimum, while metallic, whose optimum is the bound, stays held there and is
    said so."""
    spec, data, truth = _data(0.0)
    blue, where = spec.index("IL", 3)[1, 2], spec.index("metallic", 3)
    stopped = jnp.asarray(truth).at[blue].set(1e-12).at[where].set(1e-9)
    out, kept, sentences, _ = _settle(spec, data, stopped)
    np.testing.assert_allclose(np.asarray(out.phi), truth, rtol=1e-8, atol=1e-12)
    assert float(out.phi[where]) == 0.0 and not kept.free[where] and kept.free[blue]
    assert len(sentences) == 1 and sentences[0].startswith("metallic = 0"), sentences


def test_an_entry_the_first_check_could_not_judge_is_judged_at_the_end_it_reaches():
    """A Phong solve that ended with rd.g, rs.g and light 1's green intensity at 0 (the
    floor): that intensity reaches the image only through rd.g and rs.g, so at the end it
    is undetermined and the first check leaves it; once rd.g and rs.g are released and
    solved for, the check at the end they reach takes it back to the truth too
    (experiment 10's Phong seed 93)."""
    sc = scene(size=10)
    truth = pf.PhongParams([0.2, 0.3, 0.2], [0.8, 0.5, 0.3], [0.5, 0.4, 0.3], 10.0, 0.3,
                           LIGHTS)
    images = [np.nan_to_num(np.asarray(pf.render(truth, sc, lights=[k]))) for k in range(3)]
    spec = get_model("phong")
    known = {"Ia": 0.3, "IL": [LIGHTS[0], None, None]}
    values, free = spec.parse_known(known, 3)
    data = fit_data(spec, sc, as_images(images, sc.gbuffer.shape),
                    lights_per_image([[0], [1], [2]], 3, 3), values, free, None, None,
                    spec.ties(known, 3))[0]
    vector = np.asarray(spec.to_vector(truth))
    green = [spec.index("rd", 3)[1], spec.index("rs", 3)[1], spec.index("IL", 3)[1, 1]]
    stopped = jnp.asarray(vector).at[np.asarray(green)].set(1e-12)
    out = _settle(spec, data, stopped)[0]
    np.testing.assert_allclose(np.asarray(out.phi), vector, rtol=1e-8, atol=1e-12)


def test_the_check_at_a_bound_steps_only_as_far_as_lowers_the_loss():
    """Metallic held at 1 where the truth is 0, the rest at the truth: the Gauss-Newton
    step from there takes metallic to 0 and the rest past their optimum (a sum of squares
    near 1e4, from 13.6 at the bound); the start of the solve after the check is the point
    along the step that fits best (metallic 0.94 here), which fits better than the bound."""
    spec, data, truth = _data(0.0)
    where = spec.index("metallic", 3)
    at = jnp.asarray(truth).at[where].set(1.0)
    start, back = _bounds.inward(spec, at, data, jnp.zeros(truth.size, bool).at[where].set(True))
    loss = NormalEquations(spec)
    assert bool(back[where]) and 0 < float(start[where]) < 1
    assert float(loss(start, data)[2]) < float(loss(at, data)[2])


def test_the_solve_at_a_bound_and_the_free_solve_after_it_are_one_program(monkeypatch):
    """Where the check at the bound sends the fit back inside (metallic's optimum at 2e-4),
    the solve with metallic held at 0 and the free solve after it are calls of one jitted
    solve with the same static arguments and array shapes (`_bounds.polish`, its mask
    traced), so a cold fit compiles that solve once; the check between them (`inward`) runs
    no solve of its own (no loop in its program)."""
    import equinox as eqx
    import jax

    spec, data, truth = _data(2e-4)
    where = spec.index("metallic", 3)
    stopped = jnp.asarray(truth).at[where].set(1e-9)
    calls, checks, real = [], [], _bounds.polish

    def polish(*args):
        dynamic, static = eqx.partition(args, eqx.is_array)
        shapes = [(x.shape, x.dtype) for x in jax.tree_util.tree_leaves(dynamic)]
        calls.append((static, jax.tree_util.tree_structure(dynamic), shapes))
        return real(*args)

    def inward(*args):
        checks.append(str(eqx.filter_make_jaxpr(real_inward)(*args)[0]))
        return real_inward(*args)

    real_inward = _bounds.inward
    monkeypatch.setattr(_bounds, "polish", polish)
    monkeypatch.setattr(_bounds, "inward", inward)
    out, _, sentences, _ = _settle(spec, data, stopped)
    assert not sentences and float(out.phi[where]) == pytest.approx(2e-4, rel=1e-6)
    assert len(calls) == 2 and calls[0] == calls[1]
    assert len(checks) == 1 and "while" not in checks[0]


def test_solvers_without_damping_settle_at_a_bound_too():
    """Gauss-Newton's QR solve cannot hold an entry (its column of the Jacobian 0 makes the
    solve singular), so the polish at the bound fixes metallic in its data there: the fit
    at the bound is the truth, and says it converged."""
    spec, data, truth = _data(0.0)
    where = spec.index("metallic", 3)
    stopped = jnp.asarray(truth).at[where].set(1e-9).at[0].mul(1.01)
    out, kept, sentences, _ = _settle(spec, data, stopped, "gauss-newton")
    assert sentences and not kept.free[where]
    assert out.result == optx.RESULTS.successful, out.result
    np.testing.assert_allclose(np.asarray(out.phi), truth, rtol=1e-8, atol=1e-12)
