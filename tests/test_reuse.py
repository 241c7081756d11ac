"""
Importance-sampled reuse of past samples (paper section V.A, docs/algorithm.md section 10): the pooled log-ratios,
weights, KL and temperature against independent computations, the guards, and reuse in a run (when it engages, when
it drops out, a stopped iteration). Saved and resumed: tests/test_save_load.py; refused arguments: tests/test_run.py.
"""

import math

import numpy as np
import pytest
import torch as th
from scipy import stats
from stable_baselines3.common.callbacks import BaseCallback

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.common.distributions import DiagonalStudentT
from sb3_vbppe.common.reuse import MIN_RATIO, MIN_REUSE_ESS_FRACTION, ReuseBuffer, importance_ess, truncate_log_ratios
from sb3_vbppe.common.temperature import solve_temperature
from sb3_vbppe.envs import make_vec_pendulum

ALPHA, KL_BOUND = 0.9, 0.5


def t_logpdf(theta, df, loc, scale):
    return stats.t.logpdf(theta, df=df, loc=loc, scale=scale).sum(axis=-1)


def small_case(seed=0, n=4, dim=2):
    """A current Student-t p, an old q, n candidates from each with reward estimates."""
    rng = np.random.default_rng(seed)
    p = (5.0, np.array([0.2, -0.1]), np.array([0.9, 1.1]))
    q = (5.0, np.array([0.0, 0.0]), np.array([1.0, 1.0]))
    new = stats.t.rvs(df=p[0], loc=p[1], scale=p[2], size=(n, dim), random_state=rng)
    old = stats.t.rvs(df=q[0], loc=q[1], scale=q[2], size=(n, dim), random_state=rng)
    r = rng.normal(-100.0, 20.0, size=2 * n)
    v = rng.uniform(1.0, 30.0, size=2 * n)
    return p, q, new, old, r, v


def pooled_from_buffer(p, q, new, old, r, v):
    n = new.shape[0]
    buffer = ReuseBuffer(1, n, new.shape[1])
    buffer.add(old, t_logpdf(old, *q), r[n:], v[n:])
    distribution = DiagonalStudentT(p[0], p[1], p[2])
    return buffer.pool(distribution, new, t_logpdf(new, *p), r[:n], v[:n])


def test_pooled_log_ratios_are_the_densities_ratio():
    p, q, new, old, r, v = small_case()
    pooled = pooled_from_buffer(p, q, new, old, r, v)
    assert pooled.n_reused == 4
    np.testing.assert_array_equal(pooled.theta, np.concatenate([new, old]))
    np.testing.assert_allclose(pooled.log_prob, t_logpdf(pooled.theta, *p), rtol=1e-12)
    expected_rho = np.concatenate([np.zeros(4), t_logpdf(old, *p) - t_logpdf(old, *q)])
    assert np.all(np.exp(expected_rho) >= MIN_RATIO)  # no sample dropped in this case ...
    assert np.all(np.exp(expected_rho) <= np.mean(np.exp(expected_rho)) * math.sqrt(8))  # ... none truncated
    np.testing.assert_allclose(pooled.log_ratio, expected_rho, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_weights_kl_and_beta_against_brute_force(seed):
    """Weights at the solution's beta, the KL estimate and the minimiser of F, all recomputed independently."""
    p, q, new, old, r, v = small_case(seed)
    pooled = pooled_from_buffer(p, q, new, old, r, v)
    sol = solve_temperature(pooled.r_tilde, pooled.v_tilde, pooled.log_prob, ALPHA, KL_BOUND, 2.0, pooled.log_ratio)
    theta = np.concatenate([new, old])
    log_p = t_logpdf(theta, *p)
    log_q = np.concatenate([log_p[:4], t_logpdf(old, *q)])  # the current candidates were drawn from p itself
    n = theta.shape[0]

    def h_hat(beta):
        return beta * r + 0.5 * beta**2 * v - (1 - ALPHA) * log_p + log_p - log_q

    w = np.exp(h_hat(sol.beta) - h_hat(sol.beta).max())
    w /= w.sum()
    np.testing.assert_allclose(sol.weights, w, rtol=1e-9, atol=1e-14)
    kl = float(np.sum(w * np.log(n * w * np.exp(log_q - log_p))))
    assert sol.kl == pytest.approx(kl, rel=1e-9, abs=1e-12)
    assert sol.ess == pytest.approx(1.0 / np.sum(w**2), rel=1e-12)
    # beta minimises F(beta) = (1/beta) [log mean exp H^ + alpha c1 + (1 - alpha) c2] for the chosen c1.
    c2 = float(log_p.mean())

    def objective(beta):
        h = h_hat(beta)
        return (np.log(np.mean(np.exp(h - h.max()))) + h.max() + ALPHA * sol.c1 + (1 - ALPHA) * c2) / beta

    assert sol.status == "kl" and sol.c1 == KL_BOUND  # these cases have an interior minimiser of F
    grid = sol.beta * np.exp(np.linspace(-1.0, 1.0, 4001))
    assert grid[np.argmin([objective(b) for b in grid])] == pytest.approx(sol.beta, rel=2e-3)
    assert sol.objective == pytest.approx(objective(sol.beta), rel=1e-9)


def test_no_reuse_and_zero_log_ratios_are_the_plain_solve():
    rng = np.random.default_rng(3)
    r, v, logp = rng.normal(size=10), rng.uniform(0, 0.1, 10), rng.normal(size=10)
    plain = solve_temperature(r, v, logp, ALPHA, KL_BOUND, 5.0)
    zero = solve_temperature(r, v, logp, ALPHA, KL_BOUND, 5.0, np.zeros(10))
    np.testing.assert_array_equal(plain.weights, zero.weights)
    assert (plain.beta, plain.c1, plain.kl, plain.ess) == (zero.beta, zero.c1, zero.kl, zero.ess)
    with pytest.raises(ValueError, match="log_ratio"):
        solve_temperature(r, v, logp, ALPHA, KL_BOUND, 5.0, np.zeros(9))


def test_guards_drop_and_truncate():
    distribution = DiagonalStudentT(5.0, np.zeros(1), np.ones(1))
    new = np.linspace(-1.0, 1.0, 10)[:, None]
    new_log_p = distribution.log_prob(th.as_tensor(new)).numpy()

    def pooled_with(ratios):
        buffer = ReuseBuffer(1, len(ratios), 1)
        old = np.linspace(-0.5, 0.5, len(ratios))[:, None]
        log_p = distribution.log_prob(th.as_tensor(old)).numpy()
        buffer.add(old, log_p - np.log(ratios), np.zeros(len(ratios)), np.zeros(len(ratios)))
        return buffer.pool(distribution, new, new_log_p, np.zeros(10), np.zeros(10))

    # Usable weights (importance ESS 6 of 10): the sample with ratio 1e-5 is dropped, the others kept as they are.
    ratios = np.array([1.0] * 8 + [1e-5, 4.0])
    pooled = pooled_with(ratios)
    assert importance_ess(np.log(ratios)) >= MIN_REUSE_ESS_FRACTION * 10
    assert pooled.n_reused == 9 and pooled.theta.shape == (19, 1)
    np.testing.assert_allclose(pooled.log_ratio, np.concatenate([np.zeros(18), [np.log(4.0)]]), atol=1e-9)
    # Degenerate weights (one sample carries nearly all): the whole iteration is left out.
    assert pooled_with(np.array([1.0] * 9 + [1e3])).n_reused == 0
    # Truncation at sqrt(N) times the mean ratio.
    raw = np.array([0.0, 0.0, 0.0, np.log(1e6), 0.0])
    np.testing.assert_allclose(truncate_log_ratios(raw), np.minimum(raw, np.log(np.mean(np.exp(raw)) * np.sqrt(5))))
    assert truncate_log_ratios(raw)[3] < np.log(1e6)
    np.testing.assert_array_equal(truncate_log_ratios(np.zeros(4)), np.zeros(4))
    assert importance_ess(np.zeros(7)) == pytest.approx(7.0) and importance_ess(np.array([0.0, -800.0])) == 1.0


def test_high_dimensional_reuse_drops_out():
    """The paper's 1841-weight network: successive distributions are too far apart, so the update goes without reuse."""
    paper_net = dict(population_size=4, n_eval_episodes=4, seed=0)
    plain = VBPPE("MlpPolicy", make_vec_pendulum(16, seed=0), **paper_net)
    reusing = VBPPE("MlpPolicy", make_vec_pendulum(16, seed=0), reuse_iterations=2, **paper_net)
    plain.learn(4 * 16 * 200, log_interval=None)
    reusing.learn(4 * 16 * 200, log_interval=None)
    assert reusing.last_iteration.n_reused == 0
    for key, value in plain.search_distribution.state_dict().items():
        assert th.equal(value, reusing.search_distribution.state_dict()[key])


def test_ring_keeps_the_last_iterations_newest_first():
    buffer = ReuseBuffer(2, 2, 1)
    for i in range(3):
        buffer.add(np.full((2, 1), float(i)), np.zeros(2), np.full(2, float(i)), np.zeros(2))
    assert int(buffer.filled) == 2
    assert [float(buffer.theta[s, 0, 0]) for s in buffer.slots_newest_first()] == [2.0, 1.0]


def make(algo=VBPPE, reuse=2, seed=0):
    """The linear policy (4 weights): successive distributions stay close enough for reuse to engage."""
    env = make_vec_pendulum(64, seed=0)
    kwargs = dict(population_size=16, n_eval_episodes=4, seed=seed, reuse_iterations=reuse)
    return algo("LinearPolicy", env, **kwargs)


ITERATION = 16 * 4 * 200


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_first_iteration_is_the_papers_then_reuse_starts(algo):
    plain, reusing = make(algo, 0), make(algo, 2)
    plain.learn(ITERATION, log_interval=None)
    reusing.learn(ITERATION, log_interval=None)
    for key, value in plain.search_distribution.state_dict().items():
        assert th.equal(value, reusing.search_distribution.state_dict()[key])
    assert reusing.last_iteration.n_reused == 0
    # Reuse engages when an old iteration passes its ESS check (within a few iterations for this tiny policy); until
    # then the two runs stay identical.
    for _ in range(5):
        plain.learn(ITERATION, log_interval=None, reset_num_timesteps=False)
        reusing.learn(ITERATION, log_interval=None, reset_num_timesteps=False)
        if reusing.last_iteration.n_reused > 0:
            break
        assert th.equal(plain.search_distribution.loc, reusing.search_distribution.loc)
    assert (
        reusing.last_iteration.n_reused > 0
        and reusing.last_iteration.solution.weights.shape[0] == 16 + reusing.last_iteration.n_reused
    )
    assert not th.equal(plain.search_distribution.loc, reusing.search_distribution.loc)


def test_interrupted_iteration_rolls_the_buffer_back():
    model = make()
    model.learn(2 * ITERATION, log_interval=None)
    before = {k: v.clone() for k, v in model.reuse_buffer.state_dict().items()}

    class StopMidway(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 50

    model.learn(ITERATION, callback=StopMidway(), log_interval=None, reset_num_timesteps=False)
    for key, value in model.reuse_buffer.state_dict().items():
        assert th.equal(value, before[key])
