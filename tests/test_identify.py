"""The identifiability analysis on normal equations built by hand, where the singular values
of the scaled Jacobian and what must be reported are known exactly."""

import numpy as np
import pytest

from phongfit.fitting._identify import analyse, null_tolerance
from phongfit.models import Gauge

FLOAT64, FLOAT32 = null_tolerance(np.float64), null_tolerance(np.float32)


def _analyse(diagonal, phi=None, *, tol=FLOAT64, gauge=True, candidates=(),
             highlight_fields=(), jtj=None):
    jtj = np.diag(diagonal) if jtj is None else np.asarray(jtj, float)
    size = jtj.shape[0]
    phi = np.ones(size) if phi is None else np.asarray(phi, float)
    names = [f"p{k}" for k in range(size)]
    return analyse(jtj, phi, np.ones(size, bool), names=names, candidates=list(candidates),
                   lights_used=[True], highlight_fields=highlight_fields, tol=tol,
                   gauge=gauge)


def test_the_tolerances_by_precision():
    assert FLOAT64 == 1e-7 and FLOAT32 == 1e-3


def test_singular_values_are_those_of_the_jacobian_scaled_by_each_parameter_floored_at_1e_3():
    """J D with D = max(|phi|, 1e-3): a parameter of 2e-3 is scaled by its value, one of 1e-5
    by the floor 1e-3, one of -40 by 40."""
    jtj = np.diag([1e6, 4e4, 1e-2])
    report, _ = _analyse(None, phi=[2e-3, 1e-5, -40.0], jtj=jtj)
    expected = sorted([1e3 * 2e-3, 2e2 * 1e-3, 0.1 * 40], reverse=True)
    np.testing.assert_allclose(report.singular_values, expected, rtol=1e-12)
    assert report.determined


def test_a_small_parameter_well_determined_relative_to_its_size_is_not_called_undetermined():
    """p1 = 1e-3 with |J_1| = 1e3 and p2 = 1 with |J_2| = 1e-5: scaled, 1 and 1e-5, both
    above float64's cut. Unscaled, p2 would sit at 1e-8 of p1, below it."""
    report, _ = _analyse([1e6, 1e-10], phi=[1e-3, 1.0])
    np.testing.assert_allclose(report.singular_values, [1.0, 1e-5], rtol=1e-9)
    assert report.determined


def test_the_cut_is_relative_to_the_largest_singular_value():
    """Singular values 1, 1e-3 and 1e-8: the last is below 1e-7 of the largest (but not of
    the second), so it is undetermined; the others are not."""
    report, _ = _analyse([1.0, 1e-6, 1e-16])
    assert report.undetermined == ("p2",)
    assert report.messages == ("not determined by the data: p2; make one of them known",)


def test_float32_says_it_cannot_tell_for_a_direction_between_the_two_cuts():
    """A direction at 1e-4 of the largest: null for float32's cut (1e-3), not for float64's
    (1e-7); float32 reports it unresolved, naming how weak it is."""
    report, _ = _analyse([1.0, 1e-8], tol=FLOAT32)
    assert report.undetermined == ("p1",)
    (message,) = report.messages
    assert message.startswith("float32 cannot tell whether the data determine p1: they are "
                              "pinned only along a direction 1.0e-04 of the best determined "
                              "one")
    assert _analyse([1.0, 1e-8])[0].determined


@pytest.mark.parametrize("largest", [1.0, 100.0])
def test_float32_names_a_structural_null_direction_as_such(largest):
    """A direction below float64's cut too (1e-8 of the largest, whatever the largest) is
    structural: float32 reports it as not determined, not as unresolved."""
    report, _ = _analyse([largest, largest * 1e-16], tol=FLOAT32)
    assert report.undetermined == ("p1",)
    assert report.messages == ("not determined by the data: p1; make one of them known",)


def test_without_gauges_a_product_is_reported_with_the_names_it_involves():
    """Only p0 * p1 shows (J = [p1, p0] at phi = (1, 1)): the candidate gauge along
    (1, -1) in log coordinates is null. With gauge=False nothing is applied, and both names
    are undetermined, in one message; with gauges it is applied and nothing is left."""
    candidate = Gauge(np.array([1.0, -1.0]), 0, "p0 = 1: only p0 * p1 shows")
    jtj = np.ones((2, 2))
    report, applied = _analyse(None, jtj=jtj, gauge=False, candidates=[candidate])
    assert applied == []
    assert report.undetermined == ("p0", "p1")
    assert report.messages == ("not determined, only their product/ratio is: p0, p1; make "
                               "one of them known",)
    report, applied = _analyse(None, jtj=jtj, candidates=[candidate])
    assert applied == [candidate] and report.gauges == ("p0 = 1: only p0 * p1 shows",)
    assert report.determined


def test_the_highlight_message_only_where_a_highlight_parameter_is_undetermined():
    names = ["p0", "h"]
    jtj = np.diag([1.0, 1e-20])
    free = np.ones(2, bool)
    kwargs = dict(candidates=[], lights_used=[True], tol=FLOAT64, gauge=True)
    report, _ = analyse(jtj, np.ones(2), free, names=names, highlight_fields=("h",), **kwargs)
    assert report.undetermined == ("h",)
    assert report.messages[0].startswith("h are not determined: they show mostly in the "
                                         "highlight")
    report, _ = analyse(np.diag([1e-20, 1.0]), np.ones(2), free, names=names,
                        highlight_fields=("h",), **kwargs)
    assert report.undetermined == ("p0",)
    assert report.messages == ("not determined by the data: p0; make one of them known",)
