"""A process that has compiled many fits drops JAX's compiled functions before it runs out of
memory mappings (`phongfit._mappings`), and says so; the fit after it is as before."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import known_for, scene, truth

import phongfit as pf
from phongfit import _mappings


def test_this_process_reports_its_mappings_and_their_limit():
    state = _mappings.mappings()
    if state is None:
        pytest.skip("the system does not say (not Linux)")
    held, limit = state
    assert 0 < held < limit


def test_compiled_functions_are_dropped_only_past_the_share(monkeypatch):
    double = jax.jit(lambda x: 2 * x)
    double(jnp.ones(3))
    assert double._cache_size() == 1
    monkeypatch.setattr(_mappings, "mappings", lambda: (45000, 65530))
    assert not _mappings.make_room()
    assert double._cache_size() == 1
    monkeypatch.setattr(_mappings, "mappings", lambda: (50000, 65530))
    with pytest.warns(RuntimeWarning, match="50000 of the 65530 memory mappings"):
        assert _mappings.make_room()
    assert double._cache_size() == 0


def test_a_fit_makes_room_first_and_is_the_same_after(monkeypatch):
    params, sc = truth(), scene()
    images = [np.asarray(pf.render(params, sc, lights=[k])) for k in range(3)]
    options = dict(lights=[[0], [1], [2]], known=known_for(params))
    before = pf.fit(sc, images, **options)
    monkeypatch.setattr(_mappings, "mappings", lambda: (60000, 65530))
    with pytest.warns(RuntimeWarning, match="vm.max_map_count"):
        after = pf.fit(sc, images, **options)
    np.testing.assert_allclose(pf.get_model("phong").to_vector(after.params),
                               pf.get_model("phong").to_vector(before.params), rtol=1e-12)
