"""B-spline basis invariants (CONTROL.md §6): partition of unity, local support, derivatives."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.bsnn_kernel import active_into
from companion.control.bspline import UniformBSplineBasis

BASES = [(c, k) for k in (2, 3, 4) for c in (k, k + 1, 7, 12)]


@pytest.mark.parametrize("count,order", BASES)
@given(sigma=st.floats(-1.0, 1.0))
@settings(max_examples=60, deadline=None)
def test_partition_of_unity_and_nonnegative(count, order, sigma):
    vals = UniformBSplineBasis(count, order).values(sigma)
    assert vals.shape == (count,)
    assert abs(vals.sum() - 1.0) < 1e-12
    assert (vals >= -1e-15).all()


@pytest.mark.parametrize("count,order", BASES)
@given(sigma=st.floats(-1.0, 1.0))
@settings(max_examples=60, deadline=None)
def test_local_support_and_fast_path_agree(count, order, sigma):
    b = UniformBSplineBasis(count, order)
    c, active = b.active(sigma)
    full = b.values(sigma)
    assert len(active) == order
    np.testing.assert_allclose(full[c:c + order], active, atol=1e-12)
    outside = np.delete(full, range(c, c + order))
    assert np.all(outside == 0.0)


@pytest.mark.parametrize("count,order", BASES)
@given(sigma=st.floats(-1.5, 1.5))
@settings(max_examples=60, deadline=None)
def test_the_compiled_closed_forms_are_the_python_ones_bit_for_bit(count, order, sigma):
    b = UniformBSplineBasis(count, order)
    vals = np.full(4, np.nan)
    c = active_into(sigma, b._inv_h, b.intervals, order, vals)
    assert (c, tuple(vals[:order].tolist())) == b.active(sigma)


@pytest.mark.parametrize("count,order", [(7, 3), (9, 4), (5, 3), (12, 4)])
def test_derivatives_match_finite_differences(count, order):
    b = UniformBSplineBasis(count, order)
    h = 1e-6
    for sigma in np.linspace(-0.97, 0.97, 41):
        fd = (b.values(sigma + h) - b.values(sigma - h)) / (2 * h)
        np.testing.assert_allclose(b.derivatives(sigma), fd, atol=1e-5)
    # the derivatives of a partition of unity sum to zero
    assert abs(b.derivatives(0.123).sum()) < 1e-12


def test_bad_basis_is_refused():
    with pytest.raises(ValueError):
        UniformBSplineBasis(3, 5)
    with pytest.raises(ValueError):
        UniformBSplineBasis(2, 3)
