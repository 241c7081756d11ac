"""
A research prototype: VBPPE at ``K = 1`` with an honest ``v_tilde`` from a few *noise probes*, and with *split
weights*. Measured on Pendulum by ``benchmarks/sample_efficiency.py`` (variant tokens ``N``, ``P<m>``, ``V<x>``,
``W``, ``X``, ``Y``; ``benchmarks/results/reward_model.md``, fifth and sixth rounds). The probes and the tempered
noise are now the package option ``reward_model_kwargs=dict(kernel="independent", noise_probes=m, noise_pool=N,
noise_scale=x)`` (:mod:`sb3_vbppe.common.noise_probes`, seventh round), which runs the probes as rows of the
iteration's request instead of on an env of their own; the split weights, the ramp and the share-set factor lost, and
stay here with the prototype that measured them.

The question it answers: at ``K = 1`` each candidate's own return with ``v_tilde = 0`` learns fastest, but the search
distribution narrows at every update, also in the coordinates the return ignores (``docs/algorithm.md``, section
11); the paper's cure is an honest ``v_tilde``, the variance of a one-episode comparison, which ``K = 1`` cannot
estimate from the candidates' own returns. Here:

* ``noise_probes = m``: after the iteration's ``J`` episodes, its first ``m`` candidates (a random subset: the
  candidates are i.i.d. draws, or mirrored pairs) run one more episode each from a second initial state shared by
  all ``m`` (common random numbers, as the main episodes). The ``(m, 2)`` table of their two returns gives the
  interaction variance, the noise of a comparison between candidates that start from the same state (the residual
  of the two-way model, :func:`~sb3_vbppe.common.reward_models.pooled_noise_variance`, ``m - 1`` degrees of
  freedom). The probes' steps count in ``num_timesteps`` like any other: ``m`` extra episodes per iteration.
* ``noise_pool = N`` (:data:`NOISE_POOL`): the noise variance is pooled over the last ``N`` iterations (sums of
  squares over degrees of freedom). At ``K >= 2`` (no probes) the iteration's own ``(J, K)`` table gives it.
* ``v_tilde = noise_scale * sigma**2 / K`` for every candidate (``noise_scale = 1``: the honest variance; smaller: a
  tempered one, for the trade-off), with ``r_tilde`` each candidate's own mean return. With ``noise_ramp`` the factor
  grows linearly from 0 at the start of ``learn`` to ``noise_scale`` at its ``total_timesteps``: full steps early,
  the noise's brake late. With ``noise_snr`` the factor is ``noise_scale`` times the share of the noise in the
  candidates' spread, ``min(1, sigma**2 / Var_j(r_tilde))``: near 0 while the candidates differ far more than the noise,
  1 once their spread is all noise.
* ``split_weights``: the location follows the weights of the solve with ``v_tilde = 0`` (the full KL step) and the
  scale those of the solve with the noise ``v_tilde`` (eq. 6 run twice, its location from the first, its scale from
  the second): the step is not shrunk, only the narrowing.

Everything else is :class:`~sb3_vbppe.VBPPE`'s iteration (``reward_model="regression"``, ``kernel="none"``); with
``noise_probes=0`` at ``K = 1`` it is exactly that run (same draws, same weights). The noise ring is plain Python
state: these models are not for saving or resuming.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_vbppe import VBPPE
from sb3_vbppe.common.base import ENV_SEED_HIGH, _TrainingSink
from sb3_vbppe.common.reuse import WeightedSamples
from sb3_vbppe.common.reward_models import RewardEstimate, pooled_noise_variance
from sb3_vbppe.common.temperature import solve_temperature
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.rollout.engine import PopulationResult, run_vec_env

#: Iterations the noise variance is pooled over: with 4 probes, 30 degrees of freedom.
NOISE_POOL = 10


class NoiseProbeVBPPE(VBPPE):
    """
    VBPPE with the pooled noise ``v_tilde`` of the module docstring (Pendulum's vectorised env for the probes).

    :param noise_probes: ``m`` probe episodes per iteration (``K = 1``; 0: none, and at ``K >= 2`` the replicates)
    :param noise_scale: the factor on the pooled noise variance in ``v_tilde``
    :param split_weights: location from the ``v_tilde = 0`` weights, scale from the noise ``v_tilde`` weights
    :param noise_ramp: the factor grows linearly from 0 to ``noise_scale`` over ``learn``'s ``total_timesteps``
    :param noise_snr: the factor is ``noise_scale`` times the noise's share of the candidates' spread (``min(1, noise
        variance / variance of r_tilde)``)
    :param probe_env: the probes' env id (a VecEnv of ``m`` envs is made with SB3's ``make_vec_env``); ``None``:
        Pendulum's vectorised env
    :param kwargs: :class:`~sb3_vbppe.VBPPE`'s
    """

    def __init__(
        self,
        *args: Any,
        noise_probes: int = 0,
        noise_scale: float = 1.0,
        split_weights: bool = False,
        noise_ramp: bool = False,
        noise_snr: bool = False,
        probe_env: str | None = None,
        **kwargs: Any,
    ) -> None:
        self.noise_probes = int(noise_probes)
        self.noise_scale = float(noise_scale)
        self.split_weights = bool(split_weights)
        self.noise_ramp = bool(noise_ramp)
        self.noise_snr = bool(noise_snr)
        super().__init__(*args, **kwargs)
        if self.noise_probes == 1 or (self.noise_probes and self.n_eval_episodes != 1):
            raise ValueError(f"noise_probes must be 0 or >= 2, with n_eval_episodes=1; got {noise_probes}")
        self.noise_ring: deque[tuple[float, int]] = deque(maxlen=NOISE_POOL)
        self._r_tilde = np.zeros(0)
        self.probe_env: Any = None
        if self.noise_probes:
            from stable_baselines3.common.env_util import make_vec_env

            n = self.noise_probes
            self.probe_env = make_vec_pendulum(n, seed=0) if probe_env is None else make_vec_env(probe_env, n_envs=n, seed=0)

    def _evaluate(self, theta: th.Tensor, env_seed: int, callback: BaseCallback) -> PopulationResult | None:
        """The iteration's episodes, then the probes: this iteration's noise sum of squares and dof go into the ring."""
        result = super()._evaluate(theta, env_seed, callback)
        if result is None:
            return None
        fitness = self._fitness(result.returns, result.lengths)
        crn = self.common_random_numbers
        if self.probe_env is not None:
            m = self.noise_probes
            probe_seed = int(th.randint(0, ENV_SEED_HIGH, (1,), generator=self.rng.generator))
            candidates = theta[:m].to(th.float32).numpy()
            probe = run_vec_env(self.policy, self.probe_env, candidates, 1, probe_seed, _TrainingSink(self, callback), True)
            if probe is None:
                return None
            table = np.column_stack([fitness[:m, 0], self._fitness(probe.returns, probe.lengths)[:, 0]])
            self.noise_ring.append((pooled_noise_variance(table, True) * (m - 1), m - 1))
        elif fitness.shape[1] >= 2:
            n, k = fitness.shape
            dof = (n - 1) * (k - 1) if crn else n * (k - 1)
            self.noise_ring.append((pooled_noise_variance(fitness, crn) * dof, dof))
        return result

    def _estimate_rewards(self, theta: np.ndarray, fitness: np.ndarray) -> RewardEstimate:
        """Each candidate's own mean fitness, and ``v_tilde`` the (tempered, maybe ramped) pooled noise variance."""
        r_tilde = np.asarray(fitness, dtype=np.float64).mean(axis=1)
        dof = sum(d for _, d in self.noise_ring)
        noise = sum(s for s, _ in self.noise_ring) / dof if dof else 0.0
        scale = self.noise_scale
        if self.noise_ramp:
            scale *= min(1.0, self.num_timesteps / max(self._total_timesteps, 1))
        spread = float(np.var(r_tilde, ddof=1)) if r_tilde.size > 1 else 0.0
        if self.noise_snr:
            scale *= min(1.0, noise / spread) if spread > 0 else 1.0
        self._r_tilde = r_tilde
        v_tilde = np.full_like(r_tilde, scale * noise / self.n_eval_episodes)
        return RewardEstimate(r_tilde, v_tilde, None, {"noise_std": math.sqrt(noise), "noise_factor": scale})

    def _update_search_distribution(self, weighted: WeightedSamples) -> None:
        """Eq. 6 with the noise weights; with ``split_weights`` the location then comes from the ``v_tilde = 0`` solve."""
        if not self.split_weights:
            super()._update_search_distribution(weighted)
            return
        distribution = self.search_distribution
        log_prob = distribution.log_prob(th.as_tensor(weighted.theta)).numpy()  # before the update, as the solve's
        zero = solve_temperature(
            self._r_tilde, np.zeros_like(self._r_tilde), log_prob, self.alpha_, self.kl_bound, self.ess_bound, None
        )
        super()._update_search_distribution(weighted)
        scale = distribution.scale.numpy().copy()
        distribution.update(weighted.theta, self.population_size * zero.weights)
        distribution._set(float(distribution.df), distribution.loc.numpy(), scale)
