r"""Chi-squared upper quantiles for the gate's thresholds (integer degrees of freedom).

The gates need :math:`x` with :math:`Q_k(x) = P(\chi^2_k > x) = p` for k = 1, 3, 4, a few
times per run. scipy.special.chdtri does it, but importing scipy.special costs every
command about 0.4 s and 11 MB before its first report (its array-API layer loads
numpy.f2py and numpy.testing), a quarter of a 600 s log's whole replay. For integer k the
survival function has a closed form (Abramowitz & Stegun 26.4.4-5), and bisection on it
gives the quantile to the last bits; tests/estimator/test_chi2.py holds it to scipy's chdtri.

.. math::

    Q_k(x) = e^{-x/2} \sum_{j=0}^{k/2-1} \frac{(x/2)^j}{j!}        \quad (k\ \text{even})

    Q_k(x) = \operatorname{erfc}\sqrt{x/2}
             + e^{-x/2} \sum_{j=1}^{(k-1)/2} \frac{(x/2)^{j-1/2}}{\Gamma(j+1/2)}
             \quad (k\ \text{odd})
"""

from __future__ import annotations

import math

MAX_DOF = 64  # the closed form's sums stay short and exact far beyond the gates' 1-6


def chi2_survival(dof: int, x: float) -> float:
    """:math:`P(\\chi^2_{dof} > x)` for an integer ``dof`` >= 1 and ``x`` >= 0."""
    if not (isinstance(dof, int) and 1 <= dof <= MAX_DOF):
        raise ValueError(f"dof must be an integer in 1..{MAX_DOF}, got {dof!r}")
    if x <= 0.0:
        return 1.0
    half = 0.5 * x
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for j in range(1, dof // 2):
            term *= half / j
            total += term
        return math.exp(-half) * total
    root = math.sqrt(half)
    total = 0.0
    term = root / math.gamma(1.5)  # j = 1: (x/2)^(1/2) / Gamma(3/2)
    for j in range(1, (dof - 1) // 2 + 1):
        total += term
        term *= half / (j + 0.5)
    return math.erfc(root) + math.exp(-half) * total


def chi2_upper_quantile(dof: int, prob: float) -> float:
    """x with :math:`P(\\chi^2_{dof} > x)` = ``prob`` (scipy.special.chdtri(dof, prob))."""
    if not 0.0 < prob < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {prob!r}")
    lo, hi = 0.0, float(dof) + 10.0
    while chi2_survival(dof, hi) > prob:
        lo, hi = hi, 2.0 * hi
    while True:  # bisection down to adjacent floats: Q is monotone, so this ends
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if chi2_survival(dof, mid) > prob:
            lo = mid
        else:
            hi = mid
    return hi if abs(chi2_survival(dof, hi) - prob) <= abs(chi2_survival(dof, lo) - prob) else lo
