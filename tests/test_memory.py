"""Host memory while a fit's data is built: each large array is made once and let go as soon
as it is not needed (at 4096² in float64 each pixel-sized array is 70-400 MB, so a second
copy of any of them is what decides whether a fit fits the machine). NumPy reports its
allocations to `tracemalloc`, which measures the peak of each step here."""

import gc
import tracemalloc
import weakref

import numpy as np

import phongfit as pf
from phongfit._params import to_device


def _peak(fn, *args):
    """`(fn(*args), the peak of NumPy's memory while it ran, beyond what it started with)`."""
    gc.collect()
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        before = tracemalloc.get_traced_memory()[0]
        out = fn(*args)
        return out, tracemalloc.get_traced_memory()[1] - before
    finally:
        tracemalloc.stop()


def test_a_large_host_array_moved_to_the_device_is_let_go_with_its_owner():
    """The transfer held the host array through a reference cycle until the next garbage
    collection: a G-buffer or the observations stayed on the host twice until then."""
    array = np.random.default_rng(0).random(1 << 21)  # 16 MiB of float64
    alive = weakref.ref(array)
    was = gc.isenabled()
    gc.disable()
    try:
        moved = to_device(array)
        del array
        assert alive() is None
    finally:
        if was:
            gc.enable()
    assert moved.shape == (1 << 21,)


def test_a_float64_npy_image_is_read_into_one_array(tmp_path):
    """Copied out of a memory map (whose pages the process also held) and then copied again
    by a float64 conversion: now read straight into the array it returns."""
    image = np.random.default_rng(3).random((200, 300, 3))
    np.save(tmp_path / "i.npy", image)
    read, peak = _peak(pf.read_image, tmp_path / "i.npy")
    np.testing.assert_array_equal(read, image)
    assert peak < 1.2 * image.nbytes, peak / image.nbytes
