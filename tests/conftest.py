"""Suite-wide JAX settings: float64, strict dtype promotion, seeded randomness."""

import random

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture(autouse=True)
def _seed():
    random.seed(0)
    np.random.seed(0)
