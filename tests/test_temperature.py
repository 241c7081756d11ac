"""The beta / c1 solve (eqs. 10-14) against brute force, the first-order condition, REPS and edge cases."""

import math

import numpy as np
import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, special

from sb3_vbppe.common import BETA_RANGE, DiagonalGaussian, DiagonalStudentT, mean_reward_posterior, solve_temperature
from sb3_vbppe.common.temperature import MIN_REWARD_SCALE


def independent_objective(beta, r, v, logp, alpha, c1):
    """F(beta) of eq. (10), written out directly (no centring), vectorised over beta."""
    beta = np.asarray(beta, dtype=float)[..., None]
    h = beta * r + 0.5 * beta**2 * v - (1 - alpha) * logp
    lme = special.logsumexp(h, axis=-1) - np.log(len(r))
    return (lme + alpha * c1 + (1 - alpha) * np.mean(logp)) / beta[..., 0]


def independent_weights(beta, r, v, logp, alpha):
    return special.softmax(beta * r + 0.5 * beta**2 * v - (1 - alpha) * logp)


def first_order_lhs(beta, r, v, logp, alpha):
    w = independent_weights(beta, r, v, logp, alpha)
    kl = np.sum(special.rel_entr(w, np.full(len(w), 1 / len(w))))
    return kl + 0.5 * beta**2 * (w @ v) + (1 - alpha) * (w @ logp - np.mean(logp))


def pendulum_like_case(seed, n_candidates=26, n_episodes=26, spread=150.0, logp_spread=30.0):
    rng = np.random.default_rng(seed)
    quality = rng.normal(-900.0, spread, size=(n_candidates, 1))
    returns = quality + rng.normal(0.0, 60.0, size=(n_candidates, n_episodes))
    r, v = mean_reward_posterior(returns)
    logp = -2600.0 + rng.normal(0.0, logp_spread, size=n_candidates)
    return r, v, logp


CASES = [
    # (seed, alpha, kl_bound, ess_fraction)
    (0, 1 - 1 / 1841, 0.5, 0.5),
    (1, 1.0, 0.5, 0.5),
    (2, 0.9, 0.5, 0.5),
    (3, 1 - 1 / 1841, 0.5, 0.9),  # strict ESS bound: it binds
    (4, 1 - 1 / 1841, 0.05, 0.1),  # tight KL bound: it binds
    (5, 0.5, 2.0, 0.5),
    (6, 0.0, 0.5, 0.3),
]


@pytest.mark.parametrize("seed, alpha, kl_bound, ess_fraction", CASES)
def test_against_brute_force_and_first_order_condition(seed, alpha, kl_bound, ess_fraction):
    r, v, logp = pendulum_like_case(seed)
    ess_bound = ess_fraction * len(r)
    sol = solve_temperature(r, v, logp, alpha=alpha, kl_bound=kl_bound, ess_bound=ess_bound)

    assert 0.0 <= sol.c1 <= kl_bound
    np.testing.assert_allclose(sol.weights, independent_weights(sol.beta, r, v, logp, alpha), rtol=1e-8, atol=1e-14)
    assert sol.ess == pytest.approx(1 / np.sum(sol.weights**2))
    if sol.status in ("kl", "ess"):
        assert sol.ess >= ess_bound

    # F minimised over a fine log-spaced grid of beta, at the reported c1.
    grid = sol.beta * np.logspace(-2, 2, 40001)
    values = independent_objective(grid, r, v, logp, alpha, sol.c1)
    beta_brute = grid[np.argmin(values)]
    assert sol.beta == pytest.approx(beta_brute, rel=1e-3)
    assert sol.objective == pytest.approx(independent_objective(sol.beta, r, v, logp, alpha, sol.c1), rel=1e-9)

    # At the solution the first-order condition holds: L(beta) = alpha c1.
    if alpha > 0:
        assert first_order_lhs(sol.beta, r, v, logp, alpha) == pytest.approx(alpha * sol.c1, rel=1e-6, abs=1e-9)


def test_ess_bound_binds_and_c1_is_the_largest_feasible():
    r, v, logp = pendulum_like_case(3)
    alpha, ess_bound = 1 - 1 / 1841, 0.9 * 26
    sol = solve_temperature(r, v, logp, alpha=alpha, kl_bound=0.5, ess_bound=ess_bound)
    assert sol.status == "ess"
    assert 0 < sol.c1 < 0.5
    assert sol.ess >= ess_bound
    assert sol.ess == pytest.approx(ess_bound, rel=1e-6)
    # A slightly larger c1 (a slightly larger beta*) already breaks the bound.
    w_next = independent_weights(sol.beta * (1 + 1e-6), r, v, logp, alpha)
    assert 1 / np.sum(w_next**2) < ess_bound


def test_kl_bound_binds():
    r, v, logp = pendulum_like_case(4)
    sol = solve_temperature(r, v, logp, alpha=1 - 1 / 1841, kl_bound=0.05, ess_bound=0.1 * 26)
    assert sol.status == "kl"
    assert sol.c1 == 0.05


def test_ess_at_zero_fallback():
    """c1 = 0 already violates a strict ESS bound (strong entropy term): use c1 = 0 and beta*(0)."""
    r, v, logp = pendulum_like_case(7, logp_spread=5.0)
    sol = solve_temperature(r, v, logp, alpha=0.0, kl_bound=0.5, ess_bound=25.0)
    assert sol.status == "ess_at_zero"
    assert sol.c1 == 0.0 and sol.ess < 25.0
    assert first_order_lhs(sol.beta, r, v, logp, 0.0) == pytest.approx(0.0, abs=1e-9)


def test_reps_dual_limit():
    """alpha = 1 and v = 0: episodic REPS, eta* = argmin eta eps + eta log mean exp(R / eta), beta = 1 / eta*."""
    rng = np.random.default_rng(8)
    r = rng.normal(0.0, 10.0, size=20)
    eps = 0.5

    def dual(log_eta):
        eta = np.exp(log_eta)
        return eta * eps + eta * (special.logsumexp(r / eta) - np.log(len(r)))

    res = optimize.minimize_scalar(dual, bounds=(-10, 10), method="bounded", options=dict(xatol=1e-12))
    sol = solve_temperature(r, np.zeros_like(r), np.zeros_like(r), alpha=1.0, kl_bound=eps, ess_bound=1.0)
    assert sol.status == "kl"
    assert sol.beta == pytest.approx(np.exp(-res.x), rel=1e-6)
    assert sol.kl == pytest.approx(eps, rel=1e-9)


@pytest.mark.parametrize("value", [0.0, -1e9, 1e9, 3.3e-7])
def test_all_equal_returns(value):
    r = np.full(26, value)
    for v in (np.zeros(26), np.full(26, 4.0)):
        for alpha in (1.0, 1 - 1 / 1841):
            sol = solve_temperature(r, v, np.full(26, -100.0), alpha=alpha, kl_bound=0.5, ess_bound=13.0)
            np.testing.assert_allclose(sol.weights, 1 / 26, rtol=1e-12)
            assert math.isfinite(sol.beta) and sol.beta > 0
            assert math.isfinite(sol.objective) and sol.ess == pytest.approx(26.0)
            assert sol.kl == pytest.approx(0.0, abs=1e-12)
    # F is then constant or decreasing in beta: the documented cap (relative to a unit reward scale).
    sol = solve_temperature(r, np.zeros(26), np.zeros(26), alpha=1.0, kl_bound=0.5, ess_bound=13.0)
    assert sol.status == "cap" and sol.beta == pytest.approx(BETA_RANGE)


def test_one_dominant_candidate():
    r = np.full(26, -1000.0)
    r[7] = 0.0
    v = np.full(26, 1.0)
    sol = solve_temperature(r, v, np.zeros(26), alpha=1.0, kl_bound=0.5, ess_bound=13.0)
    assert np.all(np.isfinite(sol.weights)) and math.isfinite(sol.beta)
    assert sol.ess >= 13.0
    assert sol.weights[7] == sol.weights.max()
    # With a lax ESS bound the KL bound governs and the dominant candidate gets the largest share.
    sol = solve_temperature(r, v, np.zeros(26), alpha=1.0, kl_bound=0.5, ess_bound=1.0)
    assert sol.status == "kl" and sol.kl <= 0.5 + 1e-9


def test_two_candidates():
    for r in (np.array([1.0, 2.0]), np.array([-1e9, 1e9]), np.array([5.0, 5.0])):
        sol = solve_temperature(r, np.array([0.1, 0.2]), np.array([-3.0, -1.0]), alpha=0.99, kl_bound=0.5, ess_bound=1.0)
        assert np.all(np.isfinite(sol.weights)) and math.isfinite(sol.beta) and math.isfinite(sol.objective)
        assert 1.0 <= sol.ess <= 2.0 and 0.0 <= sol.kl <= math.log(2) + 1e-12


@pytest.mark.parametrize("scale", [1e-6, 1e-9, 1.0, 1e3, 1e6, 1e9])
def test_any_reward_scale(scale):
    r, v, logp = pendulum_like_case(9)
    r_s, v_s = (r - r.mean()) / 100 * scale, v / 100**2 * scale**2
    sol = solve_temperature(r_s, v_s, logp, alpha=1.0, kl_bound=0.5, ess_bound=13.0)
    ref = solve_temperature(r, v, logp, alpha=1.0, kl_bound=0.5, ess_bound=13.0)
    assert sol.beta * scale == pytest.approx(ref.beta * 100, rel=1e-6)
    np.testing.assert_allclose(sol.weights, ref.weights, rtol=1e-6, atol=1e-15)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(alpha=1.5), "alpha"),
        (dict(alpha=-0.1), "alpha"),
        (dict(alpha=math.nan), "alpha"),
        (dict(kl_bound=0.0), "kl_bound"),
        (dict(ess_bound=0.5), "ess_bound"),
        (dict(ess_bound=27.0), "ess_bound"),
        (dict(alpha="1"), "alpha"),
    ],
)
def test_argument_validation(kwargs, match):
    r, v, logp = pendulum_like_case(0)
    args = dict(alpha=1.0, kl_bound=0.5, ess_bound=13.0)
    args.update(kwargs)
    with pytest.raises((ValueError, TypeError), match=match):
        solve_temperature(r, v, logp, **args)


def test_input_validation():
    r, v, logp = pendulum_like_case(0)
    with pytest.raises(ValueError, match="r_tilde"):
        solve_temperature(np.where(np.arange(26) == 3, np.nan, r), v, logp, alpha=1.0, kl_bound=0.5, ess_bound=13.0)
    with pytest.raises(ValueError, match="v_tilde"):
        solve_temperature(r, -v, logp, alpha=1.0, kl_bound=0.5, ess_bound=13.0)
    with pytest.raises(ValueError, match="log_prob"):
        solve_temperature(r, v, logp[:5], alpha=1.0, kl_bound=0.5, ess_bound=13.0)
    with pytest.raises(ValueError, match="2 candidates"):
        solve_temperature(r[:1], v[:1], logp[:1], alpha=1.0, kl_bound=0.5, ess_bound=1.0)


# --- property-based --------------------------------------------------------------------------------------------------

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@st.composite
def problems(draw):
    n = draw(st.integers(min_value=2, max_value=30))
    r = np.array(draw(st.lists(finite, min_size=n, max_size=n)))
    v = np.array(draw(st.lists(st.floats(min_value=0.0, max_value=1e6), min_size=n, max_size=n)))
    logp = np.array(draw(st.lists(st.floats(min_value=-1e4, max_value=0.0), min_size=n, max_size=n)))
    alpha = draw(st.floats(min_value=0.0, max_value=1.0))
    kl_bound = draw(st.floats(min_value=1e-3, max_value=5.0))
    ess_bound = draw(st.floats(min_value=1.0, max_value=float(n)))
    return r, v, logp, alpha, kl_bound, ess_bound


@settings(max_examples=150, deadline=None)
@given(problems())
def test_property_outputs_are_valid(problem):
    r, v, logp, alpha, kl_bound, ess_bound = problem
    sol = solve_temperature(r, v, logp, alpha=alpha, kl_bound=kl_bound, ess_bound=ess_bound)
    n = len(r)
    assert sol.weights.shape == (n,)
    assert np.all(np.isfinite(sol.weights)) and np.all(sol.weights >= 0)
    assert sol.weights.sum() == pytest.approx(1.0, abs=1e-12)
    assert 1.0 - 1e-9 <= sol.ess <= n + 1e-9
    assert 0.0 <= sol.kl <= math.log(n) + 1e-12
    assert 0.0 <= sol.c1 <= kl_bound
    assert math.isfinite(sol.beta) and sol.beta > 0 and math.isfinite(sol.objective)
    if sol.status in ("kl", "ess", "cap"):
        assert sol.ess >= ess_bound * (1 - 1e-12)


@settings(max_examples=100, deadline=None)
@given(problems(), st.floats(min_value=-1e6, max_value=1e6))
def test_property_shift_invariance(problem, shift):
    r, v, logp, alpha, kl_bound, ess_bound = problem
    a = solve_temperature(r, v, logp, alpha=alpha, kl_bound=kl_bound, ess_bound=ess_bound)
    b = solve_temperature(r + shift, v, logp, alpha=alpha, kl_bound=kl_bound, ess_bound=ess_bound)
    # Shifting changes the centred returns only by rounding (relative to the shifted magnitude).
    tol = 1e-9 * (1 + abs(shift) / (np.ptp(r) + 1e-300))
    if a.status == b.status and tol < 1e-4:
        assert b.beta == pytest.approx(a.beta, rel=max(tol, 1e-9) * 1e3)
        np.testing.assert_allclose(b.weights, a.weights, atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(problems(), st.floats(min_value=1e-3, max_value=1e3))
def test_property_scale_equivariance_alpha_one(problem, s):
    r, v, logp, _, kl_bound, ess_bound = problem
    a = solve_temperature(r, v, logp, alpha=1.0, kl_bound=kl_bound, ess_bound=ess_bound)
    b = solve_temperature(s * r, s * s * v, logp, alpha=1.0, kl_bound=kl_bound, ess_bound=ess_bound)
    assert b.status == a.status
    reward_scale = max(np.ptp(r), np.sqrt(np.mean(v))) * min(s, 1.0)
    if reward_scale > MIN_REWARD_SCALE:  # below it (and for reward-free problems) beta is the documented cap
        assert b.beta == pytest.approx(a.beta / s, rel=1e-6)
    np.testing.assert_allclose(b.weights, a.weights, atol=1e-6)


def test_c1_line_search_stops_at_the_first_ess_violation():
    """Along beta*(c1) the ESS can dip below its bound and recover (here v = 0, alpha < 1): c1 stops at the dip."""
    r = np.array([-4.109, -3.2836, -1.0435, 3.8952, -1.1565, 4.277])
    v = np.zeros(6)
    logp = np.array([5.2098, -15.3742, 0.8991, -5.8082, -13.0351, 13.2543])
    alpha, kl_bound, ess_bound = 0.8, 2.0, 1.2833

    def ess(beta):
        w = independent_weights(beta, r, v, logp, alpha)
        return 1 / np.sum(w**2)

    beta_zero = optimize.brentq(lambda b: first_order_lhs(b, r, v, logp, alpha), 1e-6, 1e3)
    beta_kl = optimize.brentq(lambda b: first_order_lhs(b, r, v, logp, alpha) - alpha * kl_bound, 1e-6, 1e3)
    path = np.geomspace(beta_zero, beta_kl, 2001)
    along = np.array([ess(b) for b in path])
    assert along[0] >= ess_bound and along[-1] >= ess_bound and along.min() < ess_bound  # a dip, then recovery

    sol = solve_temperature(r, v, logp, alpha=alpha, kl_bound=kl_bound, ess_bound=ess_bound)
    first_crossing = path[np.argmax(along < ess_bound)]
    assert sol.status == "ess" and sol.c1 < kl_bound
    assert sol.ess >= ess_bound and sol.ess == pytest.approx(ess_bound, rel=1e-6)
    assert beta_zero <= sol.beta <= first_crossing
    assert sol.beta == pytest.approx(first_crossing, rel=5e-3)


# --- the whole update ---------------------------------------------------------------------------------------------

finite_returns = st.floats(min_value=-1e9, max_value=1e9, allow_nan=False)


@settings(max_examples=80, deadline=None)
@given(
    st.integers(min_value=2, max_value=12),
    st.integers(min_value=4, max_value=8),
    st.sampled_from([1e-9, 1.0, 1e3, 1e9]),
    st.data(),
)
def test_property_whole_update(n_candidates, n_episodes, scale, data):
    """Random returns (of any scale, ties included) through posterior, solve and both updates: all finite and valid."""
    raw = data.draw(st.lists(finite_returns, min_size=n_candidates * n_episodes, max_size=n_candidates * n_episodes))
    returns = np.array(raw).reshape(n_candidates, n_episodes) * scale / 1e9
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    theta = rng.normal(size=(n_candidates, 5))
    for dist, (r, v) in (
        (DiagonalStudentT(math.inf, np.zeros(5), np.ones(5)), mean_reward_posterior(returns)),
        (DiagonalGaussian(np.zeros(5), np.ones(5), min_std=1e-3), (returns.mean(axis=1), np.zeros(n_candidates))),
    ):
        log_prob = dist.log_prob(th.as_tensor(theta)).numpy()
        sol = solve_temperature(r, v, log_prob, alpha=1 - 1 / 5, kl_bound=0.5, ess_bound=0.5 * n_candidates)
        assert np.all(np.isfinite(sol.weights)) and sol.weights.sum() == pytest.approx(1.0)
        assert 1.0 - 1e-9 <= sol.ess <= n_candidates + 1e-9 and 0.0 <= sol.kl <= math.log(n_candidates) + 1e-12
        dist.update(theta, n_candidates * sol.weights)
        assert th.all(th.isfinite(dist.mean)) and th.all(dist.log_scale().exp() > 0)
