"""
The inverse temperature ``beta`` and the KL budget ``c1`` (paper eqs. 10-14, Algorithm 1 line 11).

Notation (``docs/algorithm.md``, sections "Notation" and "One iteration (Algorithm 1)"): for candidates ``j = 1..J``
with posterior mean return ``r_j``, variance of the mean ``v_j`` and log-density ``log p_j`` under the sampling
distribution,

* ``H_j(beta) = beta r_j + beta**2 / 2 v_j - (1 - alpha) log p_j``                         (eq. 11, flat prior phi)
* ``c2 = mean_j log p_j``                                                                  (eq. 13)
* ``F(beta) = (1 / beta) [logmeanexp_j H_j(beta) + alpha c1 + (1 - alpha) c2]``            (eq. 10)
* ``w_tilde = softmax_j H_j(beta)``, ``ESS = 1 / sum_j w_tilde_j**2``                      (eq. 12, ESS)

``F`` is convex in ``1 / beta``, so for a fixed ``c1`` its minimiser ``beta*(c1)`` is the root of the first-order
condition ``L(beta) = alpha c1`` with

    ``L(beta) = KL(w_tilde || uniform) + beta**2 / 2 sum_j w_tilde_j v_j + (1 - alpha) (sum_j w_tilde_j log p_j - c2)``

which increases with ``beta``. The constraints of eq. (14), as ``docs/algorithm.md`` reads them (section "Temperature
and KL budget (eqs. 9-14)"), are ``c1 <= kl_bound`` and ``ESS >= ess_bound``: ``c1`` grows from 0 towards ``kl_bound``
and stops at the first point where the ESS bound would be broken. Because ``beta*(c1)`` is increasing, that line
search over ``c1`` is a search over ``beta`` between ``beta*(0)`` and ``beta*(kl_bound)``: both ends are bisections on
``log beta``, the first violation is found by a short scan along the path and pinned by another bisection.

**Reused samples** (paper section V.A, ``docs/algorithm.md`` section 10): candidates drawn from earlier distributions
``q_j`` enter with ``H^_j = H_j + rho_j``, ``rho_j = log p(theta_j) - log q_j(theta_j)`` (``log p_j`` then is the
*current* log-density of every sample, and ``rho = 0`` for the current candidates). The sample estimate of
``KL(q || p)`` becomes ``KL(w_tilde || uniform) - sum_j w_tilde_j rho_j``; with it, ``L(beta)`` above is unchanged
in form and still increasing, and everything else (``F``, the ESS over all ``N`` samples, the line search) is as
without reuse.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sb3_vbppe.common.validation import check_array, check_real

#: ``beta`` is searched in ``[BETA_RANGE**-1, BETA_RANGE] / s``, where ``s`` is the scale of the rewards (the larger of
#: ``max(r) - min(r)`` and ``sqrt(mean(v))``; 1 when both are 0). At ``beta s = 1e-12`` the weights are uniform to machine
#: precision, at ``beta s = 1e12`` they are the ``beta -> infinity`` limit, so the range loses nothing. When ``F`` has no
#: finite minimiser (it keeps decreasing, e.g. all returns equal with ``alpha = 1``), ``beta`` is the upper end: the
#: documented cap.
BETA_RANGE = 1e12
#: Reward scales below this are raised to it, so that ``beta <= BETA_RANGE / MIN_REWARD_SCALE`` stays finite
#: (spreads of 1e-200 in the returns carry no information a float64 policy could act on).
MIN_REWARD_SCALE = 1e-200
#: Bisection stops when the bracket on ``log beta`` is narrower than this (a relative accuracy of ``beta`` of 1e-12).
LOG_BETA_TOL = 1e-12
#: Points of the scan for the first ESS violation between ``beta*(0)`` and ``beta*(kl_bound)``, log-spaced in ``beta``.
#: The ESS falls monotonically along that path when ``v = 0`` and ``alpha = 1`` (raising ``beta`` tilts ``w**2`` more
#: than ``w`` towards high returns); with ``v > 0`` or the entropy term it need not, and the scan catches a violation
#: anywhere on the path up to its resolution, so the rule "stop at the first violation" is kept.
ESS_SCAN_POINTS = 16
#: Points evaluated at once in each round of the bisection: the bracket is cut into ``BISECTION_POINTS + 1`` equal parts
#: and the part holding the sign change is kept, a 16-fold narrowing (four halvings) for the price of one vectorised
#: evaluation, so about 12 rounds reach :data:`LOG_BETA_TOL` from the full range.
BISECTION_POINTS = 15
#: Safety net for the bisection loop: ``log16(2 * log(BETA_RANGE) / LOG_BETA_TOL)`` is about 12 rounds.
MAX_BISECTION_ROUNDS = 60

#: Which constraint decided the solution:
#:
#: * ``"kl"``: ``c1 = kl_bound`` with ``ESS >= ess_bound``; ``beta = beta*(kl_bound)``.
#: * ``"ess"``: the ESS bound binds at some ``0 <= c1 < kl_bound``: ``ESS >= ess_bound`` with ``ESS`` equal to the bound
#:   up to the bisection tolerance.
#: * ``"ess_at_zero"``: even ``c1 = 0`` breaks the ESS bound; ``c1 = 0`` and ``beta = beta*(0)`` are used (ESS < bound).
#: * ``"cap"``: ``c1 = kl_bound`` but ``F`` has no finite minimiser; ``beta`` is the cap (see :data:`BETA_RANGE`).
SolveStatus = Literal["kl", "ess", "ess_at_zero", "cap"]


@dataclass(frozen=True)
class TemperatureSolution:
    """
    Result of :func:`solve_temperature`.

    :ivar beta: inverse temperature (units: 1 / return)
    :ivar c1: KL budget actually used, ``0 <= c1 <= kl_bound``
    :ivar weights: normalised weights ``w_tilde`` (eq. 12), shape ``(J,)``, summing to 1
    :ivar kl: the sample estimate of ``KL(q || p)`` in nats: ``KL(w_tilde || uniform)``, in ``[0, log J]``, without
        reused samples; minus ``sum w_tilde rho`` with them
    :ivar ess: effective sample size ``1 / sum w_tilde**2``, in ``[1, J]``
    :ivar objective: ``F(beta)`` of eq. (10) at the solution (units: return)
    :ivar c2: ``mean_j log p_j`` (eq. 13)
    :ivar status: which constraint decided the solution, see :data:`SolveStatus`
    """

    beta: float
    c1: float
    weights: np.ndarray
    kl: float
    ess: float
    objective: float
    c2: float
    status: SolveStatus


def _softmax_rows(h: np.ndarray) -> np.ndarray:
    """Softmax of each row of ``h`` ``(m, n)``."""
    e = np.exp(h - h.max(axis=1, keepdims=True))
    e /= e.sum(axis=1, keepdims=True)
    return e


def _kl_to_uniform_rows(w: np.ndarray) -> np.ndarray:
    """``KL(w || uniform) = sum w log(n w)`` per row, with ``0 log 0 = 0``, clipped into ``[0, log n]`` against rounding."""
    n = w.shape[1]
    terms = np.zeros_like(w)
    np.log(n * w, out=terms, where=w > 0.0)  # log(n w) where w > 0, else 0
    terms *= w
    kl = terms.sum(axis=1)
    np.maximum(kl, 0.0, out=kl)
    return np.minimum(kl, math.log(n), out=kl)


def _bisect_log_beta(g: Callable[[np.ndarray], np.ndarray], lo: float, hi: float) -> float:
    """
    Bisection for the sign change of an increasing function ``g`` of ``x = log beta`` on ``[lo, hi]`` (``g`` takes and
    returns arrays: one value per point), :data:`BISECTION_POINTS` points per round.

    Returns ``lo`` if ``g(lo) >= 0``, ``hi`` if ``g(hi) <= 0``, and otherwise the left end of the final bracket
    (where ``g <= 0``), so that inequality constraints written as ``g <= 0`` hold exactly at the returned point.
    """
    ends = g(np.array([lo, hi]))
    if ends[0] >= 0.0:
        return lo
    if ends[1] <= 0.0:
        return hi
    fractions = np.arange(1, BISECTION_POINTS + 1) / (BISECTION_POINTS + 1)
    for _ in range(MAX_BISECTION_ROUNDS):
        if hi - lo <= LOG_BETA_TOL:
            break
        points = lo + (hi - lo) * fractions
        above = np.flatnonzero(g(points) > 0.0)
        # Keep the part from the last point with g <= 0 to the first with g > 0 (all points before it have g <= 0).
        first = int(above[0]) if above.size else BISECTION_POINTS
        new_lo = float(points[first - 1]) if first > 0 else lo
        new_hi = float(points[first]) if first < BISECTION_POINTS else hi
        if new_lo == lo and new_hi == hi:
            break  # the bracket is as narrow as float64 allows
        lo, hi = new_lo, new_hi
    return lo


def solve_temperature(
    r_tilde: np.ndarray,
    v_tilde: np.ndarray,
    log_prob: np.ndarray,
    alpha: float,
    kl_bound: float,
    ess_bound: float,
    log_ratio: np.ndarray | None = None,
) -> TemperatureSolution:
    """
    Choose ``beta`` and ``c1`` (eq. 14 as read in ``docs/algorithm.md``, section "Temperature and KL budget
    (eqs. 9-14)") and return the weights.

    ``c1`` is the largest value in ``[0, kl_bound]`` such that the minimiser ``beta*(c1')`` of ``F`` keeps
    ``ESS >= ess_bound`` for every ``c1'`` in ``[0, c1]`` (the first violation stops the line search); if already
    ``c1 = 0`` breaks the ESS bound, ``c1 = 0`` is used. With ``alpha = 1`` and ``v_tilde = 0`` this is
    the episodic REPS dual with KL bound ``kl_bound``. With ``alpha = 0``, ``F`` does not depend on ``c1`` (there is no
    KL term): ``beta = beta*(0)`` and ``c1`` is reported as ``kl_bound`` if the ESS bound holds, else 0.

    The solution is invariant to adding a constant to ``r_tilde`` or to ``log_prob``, and scaling ``(r, v)`` to
    ``(s r, s**2 v)`` divides ``beta`` by ``s`` when ``alpha = 1``. It is computed stably for returns of any scale.

    :param r_tilde: posterior mean return of each candidate (eq. 7), shape ``(J,)``
    :param v_tilde: posterior variance of each mean return (eq. 8), shape ``(J,)``, >= 0 (all zeros for EPHE-RW)
    :param log_prob: ``log p(theta_j)`` summed over coordinates, shape ``(J,)``
    :param alpha: entropy coefficient in ``[0, 1]`` (the paper: ``1 - 1/D``)
    :param kl_bound: ``delta_KL`` > 0, the bound on ``c1`` (the paper: 0.5)
    :param ess_bound: ``delta_ESS`` in ``[1, J]``, the lower bound on the ESS (the paper: ``J / 2``)
    :param log_ratio: importance log-ratios ``rho_j = log p(theta_j) - log q_j(theta_j)`` of samples drawn from
        earlier distributions ``q_j`` (0 for the current candidates), shape ``(J,)``; ``None``: all drawn from ``p``
        (the paper's Algorithm 1; then ``J`` here is the number of all samples, reused ones included)
    :return: the :class:`TemperatureSolution`
    """
    r = check_array("r_tilde", r_tilde, ndim=1)
    n = r.shape[0]
    if n < 2:
        raise ValueError(f"at least 2 candidates are needed, got {n}")
    v = check_array("v_tilde", v_tilde, ndim=1, length=n)
    if np.any(v < 0.0):
        raise ValueError(f"v_tilde must be >= 0, got min {v.min()}")
    logp = check_array("log_prob", log_prob, ndim=1, length=n)
    alpha = check_real("alpha", alpha, 0.0, 1.0)
    kl_bound = check_real("kl_bound", kl_bound, low=0.0, low_inclusive=False)
    ess_bound = check_real("ess_bound", ess_bound, 1.0, float(n))
    rho = None if log_ratio is None else check_array("log_ratio", log_ratio, ndim=1, length=n)

    # Work in normalised units, b = beta * scale: shift the returns so the best is 0 (this keeps full precision in the
    # differences between the leading candidates, which decide the weights at large beta, also for returns like
    # 1e9 + small noise) and divide by the reward scale (no overflow of beta**2 v).
    r_max = float(r.max())
    scale = max(float(r_max - r.min()), math.sqrt(float(v.mean())))
    if not scale > 0.0 or not math.isfinite(scale):
        scale = 1.0
    scale = max(scale, MIN_REWARD_SCALE)
    r_n = (r - r_max) / scale
    v_n = (v / scale) / scale
    v_n_min = float(v_n.min())
    v_n_c = v_n - v_n_min
    c2 = float(logp.mean())
    logp_c = logp - c2
    entropy_coef = 1.0 - alpha
    lo, hi = -math.log(BETA_RANGE), math.log(BETA_RANGE)
    # The beta-independent part of H (eq. 11), plus the importance log-ratios of reused samples.
    offset = -entropy_coef * logp_c if rho is None else rho - entropy_coef * logp_c

    # Everything below is evaluated at many points x = log b at once: arrays (m,) of points, (m, n) of weights.
    def log_weights_at(x: np.ndarray) -> np.ndarray:
        """``H_j`` at ``b = exp(x)`` for each point, up to a constant per point (eq. 11): ``(m, n)``."""
        b = np.exp(x)[:, None]
        return b * r_n + 0.5 * b * b * v_n_c + offset

    def kl_estimate(w: np.ndarray) -> np.ndarray:
        """The sample estimate of ``KL(q || p)`` for each row of weights ``w`` (module docstring)."""
        return _kl_to_uniform_rows(w) if rho is None else _kl_to_uniform_rows(w) - w @ rho

    def lagrangian(x: np.ndarray) -> np.ndarray:
        """``L(beta)`` of the first-order condition (module docstring) at each point; ``beta**2 v = b**2 v_n``."""
        b = np.exp(x)
        w = _softmax_rows(log_weights_at(x))
        return kl_estimate(w) + 0.5 * b * b * (w @ v_n) + entropy_coef * (w @ logp_c)

    def ess_of(w: np.ndarray) -> np.ndarray:
        return 1.0 / np.einsum("ij,ij->i", w, w)

    def ess_at(x: np.ndarray) -> np.ndarray:
        return ess_of(_softmax_rows(log_weights_at(x)))

    # beta*(c1) for c1 = 0 and c1 = kl_bound (with alpha = 0 there is no c1 dependence: both are beta*(0)).
    target = alpha * kl_bound
    x_zero = _bisect_log_beta(lagrangian, lo, hi)
    x_kl = _bisect_log_beta(lambda x: lagrangian(x) - target, lo, hi) if alpha > 0.0 else x_zero
    capped = x_kl == hi and float(lagrangian(np.array([hi]))[0]) < target
    status: SolveStatus

    # Line search over c1 (eq. 14): walk beta from beta*(0) towards beta*(kl_bound) and stop at the first point that
    # breaks the ESS bound; a scan finds the first violation, a bisection then pins the crossing.
    scan = np.linspace(x_zero, x_kl, ESS_SCAN_POINTS)
    violations = np.flatnonzero(ess_at(scan) < ess_bound)
    first_bad = int(violations[0]) if violations.size else None
    if first_bad is None:
        x, c1, status = x_kl, kl_bound, ("cap" if capped else "kl")
    elif first_bad == 0:
        x, c1, status = x_zero, 0.0, "ess_at_zero"
    else:
        # ESS >= bound at scan[first_bad - 1] and < bound at scan[first_bad]: keep the side where ESS >= bound.
        x = _bisect_log_beta(lambda x: ess_bound - ess_at(x), float(scan[first_bad - 1]), float(scan[first_bad]))
        c1 = min(max(float(lagrangian(np.array([x]))[0]) / alpha, 0.0), kl_bound)
        status = "ess"

    b = math.exp(x)
    h_row = log_weights_at(np.array([x]))
    w_row = _softmax_rows(h_row)  # the same computation as in the constraints' checks above
    h, w = h_row[0], w_row[0]
    h_max = float(h.max())
    log_mean_exp = h_max + math.log(float(np.mean(np.exp(h - h_max))))
    # F of eq. (10) in the original units: the centring shifts are added back, and (1 - alpha) c2 cancels.
    objective = scale * ((log_mean_exp + alpha * c1) / b + 0.5 * b * v_n_min) + r_max
    beta = b / scale
    return TemperatureSolution(
        beta=beta,
        c1=float(c1),
        weights=w,
        kl=float(kl_estimate(w_row)[0]),
        ess=float(ess_of(w_row)[0]),
        objective=float(objective),
        c2=c2,
        status=status,
    )
