"""Variable projection of the intensities (`phongfit._project`): at each material the
intensities that fit best (at or above 0), the reduced problem's normal equations (the Schur
complement of the intensities' block, whose J^T r is half the derivative of the best fit's
|r|^2), and a race of starts on it that ends where the race on the whole problem does."""

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import scene

import phongfit as pf
from phongfit._data import flat_views
from phongfit._lookahead import bound_stopping
from phongfit._project import projection
from phongfit._solve import make_solver
from phongfit.fitting import _observe, _starts
from phongfit.models import NormalEquations

LIGHTS = [[0], [1], [2], [0, 1, 2]]  # the last image ties the lights' intensities together
TRUTHS = {
    "ggx": pf.GGXParams([0.8, 0.5, 0.3], 0.3, 0.4, [0.2, 0.15, 0.1], [0.3] * 3,
                        [[0.7, 0.7, 0.7], [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]]),
    "strauss": pf.StraussParams([0.8, 0.5, 0.3], 0.8, 0.4, 0.0, [0.3] * 3,
                                [[0.7, 0.7, 0.7], [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]]),
}


def _problem(name, known, dark=False, truth=None):
    """`(model, data)`: 4 images of a 32² sphere with noise 1e-3 (`LIGHTS`); with `dark`,
    image 2 (light 2 alone, which the last image then leaves out) is 0.05 below its ambient
    term, so that the best IL[2] is at its bound 0. `truth`: default `TRUTHS[name]`."""
    spec, sc = pf.get_model(name), scene(light_kind="directional")
    truth = TRUTHS[name] if truth is None else truth
    rng = np.random.default_rng(0)
    lights = LIGHTS[:-1] + [[0, 1]] if dark else LIGHTS
    images = [np.asarray(pf.render(truth, sc, lights=on)) for on in lights]
    if dark:
        unlit = eqx.tree_at(lambda t: t.IL, truth, truth.IL.at[2].set(0))
        images[2] = np.asarray(pf.render(unlit, sc, lights=[2])) - 0.05
    images = [image + 1e-3 * rng.standard_normal(image.shape) for image in images]
    lights_on = np.zeros((len(lights), 3))
    for i, on in enumerate(lights):
        lights_on[i, on] = 1
    values, free = spec.parse_known(known, 3)
    data = _observe.model_data(spec, sc, images, lights_on, values, free, None, None,
                               spec.ties(known, 3))[0]
    return spec, data


def _away(spec, data):
    """A material away from the truth, with intensities of 1/2."""
    truth = TRUTHS[spec.name]
    vector = np.asarray(spec.to_vector(truth)) * 1.1
    vector[spec.index("IL", 3).ravel()] = 0.5
    vector[spec.index("Ia", 3)] = np.where(np.asarray(data.free)[spec.index("Ia", 3)], 0.5,
                                           0.3)
    return jnp.asarray(np.where(np.asarray(data.free), vector, data.known))


# intensities known relative to one another: one free scale per channel (light 0's entry),
# the others tied to it by the ratios, at half the true intensities
RATIOS = (np.asarray(TRUTHS["ggx"].IL) / 2).tolist()
CASES = [("ggx", {"Ia": 0.3, "IL": [[0.7, 0.7, 0.7], None, None]}, False),
         ("ggx", {"IL": [[0.7, 0.7, 0.7], None, None]}, True),
         ("ggx", {"Ia": 0.3, "IL": RATIOS, "IL_scale": "free"}, False),
         ("strauss", {"Ia": 0.3, "t": 0.0, "IL": RATIOS, "IL_scale": "free"}, False),
         ("strauss", {"Ia": 0.3, "t": 0.0, "IL": [[0.7, 0.7, 0.7], None, None]}, True)]


@pytest.mark.parametrize("name, known, dark", CASES)
def test_the_projected_intensities_fit_best(name, known, dark):
    """Where the projection moves the intensities, |r|^2 is stationary in each free one above
    0 and grows into the range from each at 0 (the optimality conditions of least squares
    with x >= 0, which are convex): J^T r = 0 and >= 0 there."""
    spec, data = _problem(name, known, dark)
    normal_fn = NormalEquations(spec)
    project = projection(spec, data, normal_fn)
    phi, _ = eqx.filter_jit(project.best)(_away(spec, data), data)
    _, jtr, _ = normal_fn(phi, data)
    linear = project.linear()
    at_zero = linear & (np.asarray(phi) == 0)
    assert at_zero.any() == dark
    scale = np.max(np.abs(np.asarray(normal_fn(_away(spec, data), data)[1])[linear]))
    np.testing.assert_allclose(np.asarray(jtr)[linear & ~at_zero], 0, atol=1e-9 * scale)
    assert np.all(np.asarray(jtr)[at_zero] > 0)


@pytest.mark.parametrize("name, known, dark", CASES)
def test_the_reduced_normal_equations_are_the_schur_complement_and_the_best_fits_slope(
        name, known, dark):
    """Over the material: J^T J is the Schur complement of the block of the intensities
    above 0 in the whole problem's J^T J at the best intensities, and J^T r is half the
    derivative of |r|^2 at the best intensities, as the material moves (by central
    differences)."""
    spec, data = _problem(name, known, dark)
    normal_fn = NormalEquations(spec)
    project = projection(spec, data, normal_fn)
    phi0 = _away(spec, data)
    reduced = project.reduced(data, phi0)
    jtj, jtr, ssr = eqx.filter_jit(project)(phi0, reduced)
    best, _ = eqx.filter_jit(project.best)(phi0, data)
    whole_jtj, whole_jtr, whole_ssr = normal_fn(best, data)
    material = np.flatnonzero(reduced.free)
    kept = np.flatnonzero(project.linear() & (np.asarray(best) > 0))
    a, b = np.asarray(whole_jtj)[np.ix_(material, material)], np.asarray(whole_jtj)[
        np.ix_(material, kept)]
    c = np.asarray(whole_jtj)[np.ix_(kept, kept)]
    schur = a - b @ np.linalg.solve(c, b.T)
    np.testing.assert_allclose(np.asarray(jtj)[np.ix_(material, material)], schur,
                               rtol=1e-7, atol=1e-9 * np.max(np.abs(a)))
    assert float(ssr) == pytest.approx(float(whole_ssr), rel=1e-12)

    best_ssr = eqx.filter_jit(lambda p, d: normal_fn(project.best(p, d)[0], d)[2])
    for j in material:
        h = 1e-6 * max(abs(float(phi0[j])), 1)
        slope = (float(best_ssr(phi0.at[j].add(h), data))
                 - float(best_ssr(phi0.at[j].add(-h), data))) / (2 * h)
        assert slope == pytest.approx(2 * float(jtr[j]), rel=1e-4, abs=1e-7 * float(ssr))


def test_the_race_on_the_material_ends_where_the_race_on_every_parameter_does():
    """GGX's starts raced on a coarse subsample with the intensities projected out, then
    refined on the whole one, reach the optimum of the race without the projection (whose
    starts each crawl along the ridge of the intensities against the base colour)."""
    spec, data = _problem("ggx", {"Ia": 0.3, "IL": [[0.7, 0.7, 0.7], None, None]})
    normal_fn, bounds = NormalEquations(spec), spec.bounds(3)
    solver = make_solver("lm", 1e-6, 1e-8)
    starts = spec.starts(flat_views(data))
    race = eqx.filter_jit(_starts.best_start)
    most = _starts.values(data) // 4
    plain, _ = race(starts, data, solver, 64, normal_fn, bounds, coarse_values=most)
    projected, refined = race(starts, data, solver, 64, normal_fn, bounds, coarse_values=most,
                              project=projection(spec, data, normal_fn))
    assert int(refined) == starts.shape[0]
    loss = eqx.filter_jit(lambda phi: normal_fn(phi, data)[2])
    assert float(loss(projected)) == pytest.approx(float(loss(plain)), rel=1e-8)
    np.testing.assert_allclose(projected, plain, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("projected", [True, False])
def test_a_race_start_heading_for_a_bound_is_solved_there_without_the_crawl(projected):
    """A dielectric (metallic 0) raced from metallic 0.02, its intensities projected out or
    (every one known) not: optimistix's solve crawls toward the bound (still above 1e-5
    after 16 steps); the race's stops near it, holds it there and solves the rest, reaching
    in 16 steps (each solve) the optimum that the crawl reaches in hundreds."""
    truth = dataclasses.replace(TRUTHS["ggx"], metallic=0.0)
    lights = [[0.7, 0.7, 0.7], None, None] if projected else np.asarray(truth.IL).tolist()
    spec, data = _problem("ggx", {"Ia": 0.3, "IL": lights}, truth=truth)
    normal_fn, bounds = NormalEquations(spec), spec.bounds(3)
    project = projection(spec, data, normal_fn)
    assert (project is None) != projected
    metallic = spec.index("metallic", 3)
    start = _away(spec, data).at[metallic].set(0.02)
    reduced, fn = (project.reduced(data, start), project) if projected else (data, normal_fn)
    best = (lambda phi: project.best(phi, data)[0]) if projected else (lambda phi: phi)
    start = best(start)
    solver = make_solver("lm", 1e-6, 1e-8)
    loss = lambda phi: normal_fn(phi, data)[2]  # noqa: E731

    @eqx.filter_jit
    def crawl(max_steps):
        return best(_starts.solve_from(start, reduced, solver, max_steps=max_steps,
                                       normal_fn=fn, bounds=bounds)[0])

    raced, raced_loss = eqx.filter_jit(_starts._settled)(start, data, bound_stopping(solver),
                                                         16, normal_fn, bounds, project)
    assert float(raced_loss) == float(loss(raced))  # the race ranks starts by it
    assert float(crawl(16)[metallic]) > 1e-5
    assert float(raced[metallic]) <= 1e-12
    crawled = crawl(4000)
    assert float(crawled[metallic]) < 1e-8
    assert float(loss(raced)) == pytest.approx(float(loss(crawled)), rel=1e-7)
    material = np.flatnonzero(np.asarray(reduced.free))
    np.testing.assert_allclose(raced[material], crawled[material], atol=1e-6)


def _strauss_dielectric(metalness):
    """`(spec, data, normal_fn, bounds, project, start)`: the Strauss problem with metalness
    `metalness`, its intensities projected out, from metalness 0.3 and a material away from
    the truth with the intensities that fit it best."""
    truth = dataclasses.replace(TRUTHS["strauss"], m=metalness)
    spec, data = _problem("strauss", {"Ia": 0.3, "IL": [[0.7, 0.7, 0.7], None, None]},
                          truth=truth)
    normal_fn, bounds = NormalEquations(spec), spec.bounds(3)
    project = projection(spec, data, normal_fn)
    start = _away(spec, data).at[spec.index("m", 3)].set(0.3)
    return spec, data, normal_fn, bounds, project, project.best(start, data)[0]


def test_a_race_start_far_from_the_bound_it_heads_for_is_held_there_without_the_crawl():
    """Strauss with metalness 0, raced from metalness 0.3: looking within `RACE_ZONE` of the
    bound, the race holds it there in 32 steps a solve and reaches the optimum that the crawl
    reaches in hundreds; looking within `NEAR_BOUND` alone it was still crawling (metalness
    0.013 after 32 steps, 0.004 after 64)."""
    spec, data, normal_fn, bounds, project, start = _strauss_dielectric(0.0)
    m = spec.index("m", 3)
    solver = make_solver("lm", 1e-6, 1e-8)
    loss = lambda phi: normal_fn(phi, data)[2]  # noqa: E731
    raced, raced_loss = eqx.filter_jit(_starts._settled)(start, data, bound_stopping(solver),
                                                         32, normal_fn, bounds, project)
    assert float(raced_loss) == float(loss(raced))
    assert float(raced[m]) <= 1e-12
    crawled = eqx.filter_jit(lambda: project.best(_starts.solve_from(
        start, project.reduced(data, start), solver, max_steps=4000, normal_fn=project,
        bounds=bounds)[0], data)[0])()
    assert float(crawled[m]) < 1e-10
    assert float(loss(raced)) == pytest.approx(float(loss(crawled)), rel=1e-9)


@pytest.mark.parametrize("metalness", [0.0, 0.05])
def test_the_race_keeps_a_hold_only_where_the_bound_is_the_optimum(metalness):
    """Held at metalness 0 with the rest solved, the Gauss-Newton step with metalness free
    again takes it past the bound where the truth is 0 (the bound is the optimum), and back
    inside where it is 0.05 (`_crossing`, the Karush-Kuhn-Tucker condition the wide hold
    is kept by); the race from 0.3 ends at the optimum either way."""
    spec, data, normal_fn, bounds, project, start = _strauss_dielectric(metalness)
    m = spec.index("m", 3)
    reduced = project.reduced(data, start)
    held = jnp.zeros(start.shape, bool).at[m].set(True)
    solver = make_solver("lm", 1e-6, 1e-8)

    @eqx.filter_jit
    def at_the_bound():
        phi = _starts.solve_from(start.at[m].set(0.0), reduced, solver, max_steps=256,
                                 normal_fn=project, bounds=bounds, held=held)[0]
        return _starts._crossing(phi, *project(phi, reduced)[:2], reduced, held)

    assert bool(at_the_bound()[m]) == (metalness == 0)
    raced, _ = eqx.filter_jit(_starts._settled)(start, data, bound_stopping(solver), 64,
                                                normal_fn, bounds, project)
    assert float(raced[m]) == pytest.approx(metalness, abs=1e-3)


def test_held_entries_of_a_solve_stay_at_their_start():
    spec, data = _problem("ggx", {"Ia": 0.3, "IL": [[0.7, 0.7, 0.7], None, None]})
    normal_fn, bounds = NormalEquations(spec), spec.bounds(3)
    start = _away(spec, data)
    held = jnp.zeros(start.shape, bool).at[spec.index("roughness", 3)].set(True)
    solve = eqx.filter_jit(lambda held: _starts.solve_from(
        start, data, make_solver("lm", 1e-6, 1e-8), max_steps=64, normal_fn=normal_fn,
        bounds=bounds, held=held)[0])
    phi, free = solve(held), solve(jnp.zeros_like(held))
    roughness = spec.index("roughness", 3)
    assert float(phi[roughness]) == pytest.approx(float(start[roughness]), rel=1e-12)
    assert abs(float(free[roughness]) - float(start[roughness])) > 1e-3


def test_there_is_nothing_to_project_without_free_intensities_or_free_material():
    spec, data = _problem("ggx", {"Ia": 0.3, "IL": np.asarray(TRUTHS["ggx"].IL).tolist()})
    assert projection(spec, data, NormalEquations(spec)) is None
    phong = pf.get_model("phong")
    assert projection(phong, data, NormalEquations(phong)) is None
    _, known = spec.parse_known({"base_color": 0.5, "roughness": 0.3, "metallic": 0.1,
                                 "ra": 0.1}, 3)
    material_known = dataclasses.replace(data, free=tuple(bool(f) for f in known))
    assert projection(spec, material_known, NormalEquations(spec)) is None


def test_a_race_with_a_solver_that_cannot_hold_does_not_hold(monkeypatch):
    """Gauss-Newton's QR step solve is singular with an entry held (its column of the
    Jacobian 0), so its race solves each start free, never with a mask, and still reaches
    the bound's optimum (as the free solve after a hold would)."""
    spec, data, normal_fn, bounds, project, start = _strauss_dielectric(0.0)
    masks, real = [], _starts.solve_normals

    def solve_normals(*args, **kwargs):
        masks.append(kwargs.get("held"))
        return real(*args, **kwargs)

    monkeypatch.setattr(_starts, "solve_normals", solve_normals)
    loss = lambda phi: normal_fn(phi, data)[2]  # noqa: E731
    raced, raced_loss = eqx.filter_jit(_starts._settled)(
        start, data, make_solver("gauss-newton", 1e-6, 1e-8), 256, normal_fn, bounds, project)
    assert masks == [None]
    assert np.isfinite(float(raced_loss)) and float(raced_loss) == float(loss(raced))


def test_each_start_of_the_race_is_given_up_above_hopeless_times_the_best_before_it(
        monkeypatch):
    """The race hands each start's solves the ceiling `HOPELESS` times the least loss of the
    starts refined before it (none for the first), over which `RaceLM` gives a start up."""
    import jax

    from phongfit._lookahead import HOPELESS

    spec, data = _problem("ggx", {"Ia": 0.3, "IL": [[0.7, 0.7, 0.7], None, None]})
    normal_fn, bounds = NormalEquations(spec), spec.bounds(3)
    project = projection(spec, data, normal_fn)
    starts = spec.starts(flat_views(data))
    seen, real = [], _starts._settled

    def settled(start, data, solver, *args):
        phi, ssr = real(start, data, solver, *args)
        jax.debug.callback(lambda c, s: seen.append((float(c), float(s))), solver.ceiling, ssr)
        return phi, ssr

    monkeypatch.setattr(_starts, "_settled", settled)
    race = eqx.filter_jit(_starts._race)
    _, refined = race(starts, _starts.coarse(data, _starts.values(data) // 4), make_solver(
        "lm", 1e-6, 1e-8), 64, normal_fn, bounds, project)
    jax.effects_barrier()
    assert len(seen) == int(refined) == starts.shape[0] > 1
    ceilings, losses = np.array(seen).T
    np.testing.assert_array_equal(
        ceilings, HOPELESS * np.minimum.accumulate(np.r_[np.inf, losses[:-1]]))
