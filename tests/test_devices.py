"""Fits across devices: pixels sharded over 4 forced CPU devices give the parameters of the
one-device fit (the Phong family's sufficient statistics and the default blockwise normal
equations both, and a multi-view fit's data grouped by view)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = """
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from helpers import MODEL_CASES, scene
import phongfit as pf
from phongfit.fitting import _shard

assert len(jax.devices()) == 4
sc = scene(size=16)
lights = [[0], [1, 2], [0, 1, 2]]
for name, params, known in [c for c in MODEL_CASES if c[0] in ("phong", "ggx")]:
    rng = np.random.default_rng(0)
    images = [np.asarray(pf.render(params, sc, model=name, lights=on))
              + rng.normal(0, 0.003, (16, 16, 3)) for on in lights]
    kw = dict(model=name, known=known, lights=lights, compare=False)
    one, four = pf.fit(sc, images, devices=1, **kw), pf.fit(sc, images, devices=4, **kw)
    spec = pf.get_model(name)
    a, b = np.asarray(spec.to_vector(one.params)), np.asarray(spec.to_vector(four.params))
    scale = np.maximum(np.abs(a), 1e-3)
    print(name, one.devices, four.devices, float(np.max(np.abs(a - b) / scale)))
parts = [scene(size=size) for size in (16, 12)]  # a multi-view fit: its data grouped by view
views = pf.Scene.from_views([(p.camera, p.gbuffer) for p in parts], parts[0].lights)
name, params, known = MODEL_CASES[0]
images = [np.asarray(pf.render(params, views.single_view(v), lights=[v])) for v in (0, 1)]
kw = dict(known=known, lights=[[0], [1]], views=[0, 1], compare=False, saturation=None)
one, four = pf.fit(views, images, devices=1, **kw), pf.fit(views, images, devices=4, **kw)
a, b = (np.asarray(pf.get_model(name).to_vector(r.params)) for r in (one, four))
print("views", one.devices, four.devices, float(np.max(np.abs(a - b) / np.abs(a))))
observed = jax.numpy.zeros((2, 64, 3))
data = pf.models.ModelData(None, observed, observed, observed[:, :1], observed[:, :1, 0],
                           observed[:, :1, 0], observed[0, :3, 0], (True,) * 3)
sharded, count = _shard.shard_pixels(data, 4)
print("shards", count, len(sharded.observed.sharding.device_set))
"""


@pytest.mark.slow  # about 40 s on 2 cores: four fits in a fresh process
def test_four_devices_give_the_one_device_fit():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
           "PYTHONPATH": str(Path(__file__).parent)}
    run = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    lines = dict(line.split(" ", 1) for line in run.stdout.splitlines())
    for name in ("phong", "ggx", "views"):
        one, four, difference = lines[name].split()
        assert (one, four) == ("1", "4") and float(difference) < 1e-10, lines[name]
    assert lines["shards"] == "4 4"


def test_more_devices_than_visible_is_refused():
    import phongfit as pf
    from phongfit.fitting._shard import device_count

    with pytest.raises(pf.InputError) as error:
        device_count(99)
    assert error.value.field == "devices"
