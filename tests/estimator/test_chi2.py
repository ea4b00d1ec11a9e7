"""The gate's chi-squared quantiles against scipy's (an independent implementation)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import chdtrc, chdtri
from trimouse.estimator.chi2 import chi2_survival, chi2_upper_quantile


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 5, 6, 9])
def test_survival_function_matches_scipy(dof: int) -> None:
    for x in np.concatenate([[1e-9, 1e-3], np.linspace(0.05, 120.0, 97)]):
        assert chi2_survival(dof, float(x)) == pytest.approx(chdtrc(dof, x), rel=1e-11)


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 6])
def test_upper_quantile_matches_scipy_chdtri(dof: int) -> None:
    for p in np.concatenate([np.logspace(-14, -1, 27), [0.2, 0.5, 0.9, 0.999]]):
        assert chi2_upper_quantile(dof, float(p)) == pytest.approx(chdtri(dof, p), rel=1e-12)


def test_out_of_range_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="probability"):
        chi2_upper_quantile(3, 0.0)
    with pytest.raises(ValueError, match="probability"):
        chi2_upper_quantile(3, 1.0)
    with pytest.raises(ValueError, match="dof"):
        chi2_survival(0, 1.0)
    with pytest.raises(ValueError, match="dof"):
        chi2_survival(2.5, 1.0)  # type: ignore[arg-type]
