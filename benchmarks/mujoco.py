"""
MuJoCo locomotion: VBPPE and EPHE-RW against sb3-contrib's ARS at equal env-step budgets, with rliable statistics.

* VBPPE and EPHE-RW use their packaged zoo entries (``sb3_vbppe/zoo/hyperparams/{vbppe,ephe_rw}.yml``: hand-set
  LinearPolicy, observation normalisation inside the policy, J = 16, K = 4; on Walker2d ``alive_bonus_offset: -1``
  as ARS's, not on Hopper, where it did worse in the tuning trials), except VBPPE on InvertedDoublePendulum-v5,
  whose entry is tuned (MLP [16], no normalisation, J = 42, K = 15; the yml comment gives the study).
* ARS uses the RL Zoo's own ARS hyperparameters (rl_zoo3's ``hyperparams/ars.yml``, its ``-v4`` entries for our
  ``-v5`` tasks): LinearPolicy, ``VecNormalize(norm_obs=True, norm_reward=False)`` where the zoo has it, its
  ``n_delta``, ``n_top``, ``learning_rate``, ``delta_std`` and ``alive_bonus_offset``. The zoo has no
  InvertedDoublePendulum entry for ARS: there :data:`ARS_FALLBACK` (its Hopper settings) is used.
* Budgets (:data:`TASKS`): Swimmer-v5 2e6, InvertedDoublePendulum-v5 1e6, Hopper-v5, HalfCheetah-v5 and
  Walker2d-v5 3e6 env steps (the zoo's own ARS budgets are 2e6 for Swimmer, 7e6 for Hopper, 1.25e7 for HalfCheetah
  and 7.5e7 for Walker2d).
* VBPPE variants (:data:`VARIANTS`, issue 23): the packaged entry of each task with fewer episodes per candidate and
  the reward model's options, e.g. ``--algos vbppe_k1``; ``results/mujoco_issue23.md`` is their study.
  ``--first-seed 100 --budget 1000000`` runs tuning seeds on a shorter budget (keep them in their own ``--output``).
* sep-CMA-ES (``--algos sepcma``, issue 33; :class:`SepCMA`), an UNTUNED anchor: pycma's ``CMAEvolutionStrategy``
  with ``CMA_diagonal=True`` (Ros & Hansen 2008) on ARS's policy, ``clip(W x, low, high)`` without a bias, and what
  ARS gets from its zoo entry: observation normalisation where the entry has it (ARS-style, frozen during an
  iteration, :mod:`sb3_vbppe.common.obs_norm`) and its ``alive_bonus_offset`` in the fitness. :data:`SEPCMA` holds
  its settings; every env step of every candidate episode counts towards the budget. Results of issue 33:
  ``--output benchmarks/results/mujoco_issue33``, reported beside issue 23's runs with ``--compare
  benchmarks/results/mujoco_issue23``.
* PGPE with ClipUp (``--algos pgpe``, issue 33; :class:`~benchmarks.anchors.PGPEClipUp`), an UNTUNED anchor too:
  evotorch's functional PGPE with the ClipUp paper's Walker2d settings (:data:`~benchmarks.anchors.PGPE`) on the
  same policy, normalisation, offset and counting as sep-CMA-ES. Both anchors live in ``benchmarks/anchors.py``.
* Every ``budget / EVAL_POINTS`` steps (at the first iteration end after it) the current policy is evaluated on
  ``EVAL_EPISODES`` fresh episodes (seeds disjoint from training) with deterministic actions: VBPPE and EPHE-RW with
  the ensemble u* and with the mean-parameter policy, ARS with its policy (under the training ``VecNormalize``
  statistics, frozen), sep-CMA-ES with its distribution's mean (under its observation statistics).

``--ray-workers N`` runs VBPPE's and EPHE-RW's episodes on a :class:`~sb3_vbppe.distributed.RayEvaluator` of ``N``
workers (the entry's ``n_envs`` shared between them, 4 chunks per worker), on a local Ray instance started by each run,
or on the cluster at ``--ray-address`` (e.g. ``auto`` after ``ray start``; needed when ``--workers`` runs several runs
at once, so that they share one cluster). sb3-contrib's ARS has no Ray path and runs in-process. On Ray a seed's run
is the same for any ``N`` (every episode is reset from its own seed), but not the in-process run of that seed, whose
VecEnv is seeded once per iteration: the same algorithm, another random stream, so keep such runs in their own
``--output`` folder if they are to be compared bit for bit.

Each (algorithm, task, seed) writes ``runs/<algo>_<task>_seed<s>.csv`` when it finishes; a rerun skips what exists.
Runs are interleaved (seed 0 of every algorithm and task first) so that an interrupted sweep has balanced seeds, or,
with ``--order tasks``, task by task in the order of ``--tasks``.

    pip install -e ".[benchmarks,mujoco,zoo]" rliable
    python -m benchmarks.mujoco --workers 2              # all runs, then the report
    python -m benchmarks.mujoco --report-only           # table and figures from the runs there
    python -m benchmarks.mujoco --smoke                 # a few thousand steps of everything (CI)
    python -m benchmarks.mujoco --workers 1 --algos sepcma --output benchmarks/results/mujoco_issue33 \
        --compare benchmarks/results/mujoco_issue23   # sep-CMA-ES (pip install cma), reported beside issue 23's runs
    python -m benchmarks.mujoco --workers 1 --algos pgpe --output benchmarks/results/mujoco_issue33 \
        --compare benchmarks/results/mujoco_issue23   # PGPE + ClipUp (pip install evotorch)
    RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 python -m benchmarks.mujoco --workers 1 --ray-workers 2 --output ray_runs
"""

from __future__ import annotations

import argparse
import csv
import functools
import io
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from benchmarks._runs import archived_files, claim, run_all, write_rows
from benchmarks.anchors import PGPE, SEPCMA, ClippedLinearPolicy, LinearSearch, PGPEClipUp, SepCMA  # noqa: F401 (re-exported)

RESULTS = Path(__file__).resolve().parent / "results" / "mujoco"
#: task -> env-step budget of every algorithm
TASKS: dict[str, int] = {
    "Swimmer-v5": 2_000_000,
    "InvertedDoublePendulum-v5": 1_000_000,
    "Hopper-v5": 3_000_000,
    "HalfCheetah-v5": 3_000_000,
    "Walker2d-v5": 3_000_000,
}


def _unsmoothed(episodes: int, reward_model: str, **extra: Any) -> tuple[str, dict[str, Any]]:
    """
    VBPPE scoring each candidate by its own mean over ``episodes`` (``reward_model``: ``"SampleMean()"`` without
    ``v_tilde``, ``"PooledNoise(...)"`` with it), common random numbers; ``extra``: further overrides of the entry.
    """
    return "vbppe", dict(n_eval_episodes=episodes, common_random_numbers=True, reward_model=reward_model, **extra)


#: VBPPE settings beyond the packaged entries (issue 23): name -> (algorithm, overrides of its entry on every task).
#: ``vbppe_k1`` / ``vbppe_k2``: one / two episodes per candidate, each candidate's own mean return with ``v_tilde = 0``
#: (``SampleMean()``; 0.2.0: ``kernel="none"``), common random numbers; ``vbppe_k2i``: two episodes per candidate, each
#: candidate's own mean with the noise variance pooled over the population (``PooledNoise()``; 0.2.0:
#: ``kernel="independent"``), common random numbers
#: (``results/reward_model.md`` measures all three on Pendulum). ``vbppe_k1s`` / ``vbppe_k2s``: ``vbppe_k1`` /
#: ``vbppe_k2`` with the larger step of that page's fourth round (``ess_fraction`` 0.2 / 0.3, so that the KL bound
#: rather than the ESS bound sets it). ``vbppe_k1n``: Pendulum's closest setting to its 2e6-step aim
#: (``results/reward_model.md``): one episode, ``ess_fraction=0.3``, ``kl_bound=1`` and 3% of the noise variance of
#: four probe episodes per iteration as ``v_tilde``, now the package's ``PooledNoise(probes=4, scale=0.03)`` (its
#: recorded runs, ``results/mujoco_issue23_tuning``, were made with the research prototype ``benchmarks/noise_probes.py``
#: at commit c65a234, retired in 0.3.0; pooled over one iteration as the prototype did). ``vbppe_k2_small`` /
#: ``vbppe_k2i_small``: ``vbppe_k2`` / ``vbppe_k2i`` started as ARS's Hopper entry explores, ``init_std``
#: :data:`ARS_START_STD` (ARS's ``delta_std``) and the alive bonus cancelled (``alive_bonus_offset=-1``);
#: ``vbppe_k2i_small_d2`` adds ``kl_bound=2`` (ARS's steps are about 2.4 of its perturbation's widths long, which
#: ``c1 <= 2`` allows eq. 6's location: ``mujoco_issue23.md``).
#: ``vbppe_csa`` / ``vbppe_csa_d4`` / ``vbppe_clipup`` / ``ephe_rw_csa`` (issue 33): the packaged entry with a step
#: control after the update (:mod:`sb3_vbppe.common.step_control`): cumulative step-size adaptation with Hansen's
#: damping or four times it, or ClipUp with a largest step of 0.3 (about ARS's Hopper step, ``mujoco_issue23.md``).
#: ``vbppe_csa_d4_offset``: ``vbppe_csa_d4`` with ARS's ``alive_bonus_offset=-1`` on every task (the Walker2d entry has it
#: already): the ~1,000 that a standing Hopper earns is its alive bonus, which the offset cancels in the fitness.
#: ``vbppe_csa_sep``: CSA with Hansen's damping and the width's variance moved 10% of the way to eq. (6)'s each iteration
#: (``scale_rate=0.1``, sep-CMA-ES's rank-mu rate for the linear policies' D = 36-108 at an ESS of 8).
#: ``vbppe_ars_clipup`` / ``vbppe_ars_clipup_s02``: VBPPE set up as ARS's Hopper entry searches, with a step in
#: parameter units over a held width: ARS's width (``init_std`` :data:`ARS_START_STD`, held: ``scale_rate=0``), its
#: mirrored samples, one episode each, the alive bonus cancelled, and the location moved by ClipUp along eq. (6)'s
#: direction at a largest step of 0.05 / 0.02 (ARS's Hopper step, ``learning_rate / (n_top * std(R)) * sum (r+ - r-)
#: delta``, is about 0.04 long for D = 33: ``0.01 * sqrt(33) * 1.5 / 2``).
#: ``vbppe_ars_clipup_s02`` did better on Hopper-v5 and Walker2d-v5's tuning seeds (100-101, 1e6 steps,
#: ``results/step_control.md``), the 0.05 one on the other three (``vbppe_ars_clipup_tuned`` below takes each task's).
#: The ablation of ``vbppe_ars_clipup_s02``, one part out at a time: ``_fit`` eq. (6)'s width (``scale_rate=1``),
#: ``vbppe_ars_eq6`` no step control (eq. 6's step and width, from ARS's width), ``_wide`` the entry's ``init_std`` of
#: 0.25 (held), ``_no_offset`` the alive bonus kept, ``_unmirrored`` independent samples.
#: ``ephe_rw_ars_clipup``: EPHE-RW with the same settings (its own reward estimate, each candidate's return).
#: The zoo's ARS Hopper entry's ``delta_std``: the width of its perturbations of the linear policy.
ARS_START_STD = 0.025


#: ``vbppe_ars_clipup_tuned``: ``vbppe_ars_clipup_s02`` with the largest step of each task chosen on the tuning seeds
#: (100-101, 1e6 steps, mean final score; ``results/step_control.md``): 0.02 on Hopper-v5 (2944 against 2939 at 0.05)
#: and Walker2d-v5 (1579 against 1317), 0.05 on HalfCheetah-v5 (2967 against 2061), Swimmer-v5 (202 against 192) and
#: InvertedDoublePendulum-v5 (6636 against 596), as the RL Zoo's ARS entries set a learning rate per task. On Hopper-v5
#: and Walker2d-v5 it is ``vbppe_ars_clipup_s02`` itself (a test checks that the entries are equal).
FAST_CLIPUP = "ClipUpStep(max_speed=0.05, scale_rate=0.0)"
FAST_CLIPUP_TASKS = ("HalfCheetah-v5", "Swimmer-v5", "InvertedDoublePendulum-v5")


def _ars_like(**changes: Any) -> tuple[str, dict[str, Any]]:
    """``vbppe_ars_clipup_s02``'s overrides of the entry, with ``changes`` (a value ``None``: the entry's own)."""
    overrides: dict[str, Any] = dict(
        init_std=ARS_START_STD,
        alive_bonus_offset=-1.0,
        mirrored_sampling=True,
        step_control="ClipUpStep(max_speed=0.02, scale_rate=0.0)",
    )
    overrides.update(changes)
    return _unsmoothed(1, "SampleMean()", **{key: value for key, value in overrides.items() if value is not None})


VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "vbppe_k1": _unsmoothed(1, "SampleMean()"),
    "vbppe_k2": _unsmoothed(2, "SampleMean()"),
    "vbppe_k2i": _unsmoothed(2, "PooledNoise()"),
    "vbppe_k1s": _unsmoothed(1, "SampleMean()", ess_fraction=0.2),
    "vbppe_k2s": _unsmoothed(2, "SampleMean()", ess_fraction=0.3),
    "vbppe_k1n": _unsmoothed(1, "PooledNoise(probes=4, scale=0.03)", ess_fraction=0.3, kl_bound=1.0),
    "vbppe_k2_small": _unsmoothed(2, "SampleMean()", init_std=ARS_START_STD, alive_bonus_offset=-1.0),
    "vbppe_k2i_small": _unsmoothed(2, "PooledNoise()", init_std=ARS_START_STD, alive_bonus_offset=-1.0),
    "vbppe_k2i_small_d2": _unsmoothed(2, "PooledNoise()", init_std=ARS_START_STD, alive_bonus_offset=-1.0, kl_bound=2.0),
    # Issue 33: the packaged entries with a step control after eq. (6) (sb3_vbppe.common.step_control).
    "vbppe_csa": ("vbppe", dict(step_control="CumulativeStepSize()")),
    "vbppe_csa_d4": ("vbppe", dict(step_control="CumulativeStepSize(damping_factor=4.0)")),
    "vbppe_clipup": ("vbppe", dict(step_control="ClipUpStep(max_speed=0.3)")),
    "ephe_rw_csa": ("ephe_rw", dict(step_control="CumulativeStepSize()")),
    "vbppe_csa_d4_offset": ("vbppe", dict(step_control="CumulativeStepSize(damping_factor=4.0)", alive_bonus_offset=-1.0)),
    "vbppe_csa_sep": ("vbppe", dict(step_control="CumulativeStepSize(scale_rate=0.1)")),
    "vbppe_ars_clipup": _ars_like(step_control=FAST_CLIPUP),
    "vbppe_ars_clipup_s02": _ars_like(),
    "vbppe_ars_clipup_tuned": (
        "vbppe",
        dict(_ars_like()[1], per_task={task: dict(step_control=FAST_CLIPUP) for task in FAST_CLIPUP_TASKS}),
    ),
    # the ablation of vbppe_ars_clipup_s02 (chosen on the tuning seeds): one part taken out at a time
    "vbppe_ars_clipup_fit": _ars_like(step_control="ClipUpStep(max_speed=0.02)"),
    "vbppe_ars_eq6": _ars_like(step_control=None),
    "vbppe_ars_clipup_wide": _ars_like(init_std=0.25),
    "vbppe_ars_clipup_no_offset": _ars_like(alive_bonus_offset=0.0),
    "vbppe_ars_clipup_unmirrored": _ars_like(mirrored_sampling=False),
    "ephe_rw_ars_clipup": ("ephe_rw", {k: v for k, v in _ars_like()[1].items() if k != "reward_model"}),
}
#: the untuned anchors of issue 33 (``benchmarks/anchors.py``): name -> class
LINEAR_SEARCHES: dict[str, Callable[[str, int], LinearSearch]] = {"sepcma": SepCMA, "pgpe": PGPEClipUp}
ALGOS = ("vbppe", "ephe_rw", "ars", *LINEAR_SEARCHES, *VARIANTS)
#: the algorithms that act with one policy (no ensemble): their mean-parameter policy is the policy
SINGLE_POLICY = ("ars", *LINEAR_SEARCHES)
SEEDS = 5
EVAL_EPISODES = 10
EVAL_POINTS = 20
#: Bootstrap resamples of every confidence interval (rliable's default); each curve point of the figure gets a quarter.
BOOTSTRAP_REPS = 2000
#: The seed of the bootstrap, so that a report of the same runs is the same page
BOOTSTRAP_SEED = 0
#: ``--smoke``: a few resamples, enough to exercise the report (its intervals mean nothing with one seed anyway).
SMOKE_REPS = 20
EVAL_SEED_OFFSET = 3_000_000
#: What the RL Zoo's benchmark table reports for ARS (one run each, at the zoo's budgets), for the README's comparison
#: and as the normalising score (see :data:`REFERENCE_SCORES`).
ZOO_ARS_REPORTED = {"Swimmer-v5": 355.0, "Hopper-v5": 3344.0, "HalfCheetah-v5": 4815.0}
#: Walker2d is not in the zoo's benchmark table; the zoo's published ARS agent for Walker2d-v3 (its model card on the
#: Hugging Face hub, ``sb3/ars-Walker2d-v3``, 7.5e7 steps) reports a mean return of 2958.4.
ZOO_ARS_REPORTED["Walker2d-v5"] = 2958.4
#: Scores are normalised per task as ``(score - random) / (reference - random)``: the reference is the zoo's ARS score
#: where it reports one, and for InvertedDoublePendulum the task's ceiling (10 per step for 1000 steps is its largest
#: possible return; the best policies get about 9,360). ``random`` is a uniformly random policy's mean return,
#: measured here on 100 episodes.
REFERENCE_SCORES = {**ZOO_ARS_REPORTED, "InvertedDoublePendulum-v5": 10_000.0}
#: ARS settings where the zoo has none (InvertedDoublePendulum): the zoo's Hopper entry.
ARS_FALLBACK = "Hopper-v4"
COLUMNS = ["timesteps", "eval_return", "eval_std", "eval_mean_policy", "wall_seconds"]
#: Written since 0.3.0 for our algorithms at every evaluation (empty for ARS and the anchors; older files lack them):
#: the search distribution's entropy per parameter and what the step control logged of the last iteration.
TRACE_COLUMNS = ["entropy_per_param", "step_global_factor", "step_path_length", "step_norm", "step_speed"]


#: The packaged VBPPE entries of 0.3.0 for the tasks whose packaged entry has since changed (to
#: ``vbppe_ars_clipup_tuned``'s, after its evaluation: ``results/step_control.md``). This benchmark's ``vbppe``, and
#: every variant built on it, keeps them, so that its recorded runs (``mujoco_issue23`` and the studies before) stay
#: the runs of their names; :func:`packaged_names` says which names run the packaged entry now.
VBPPE_0_3_ENTRIES: dict[str, dict[str, Any]] = {
    task: dict(
        n_envs=16,
        n_timesteps=3e6,
        policy="LinearPolicy",
        population_size=16,
        n_eval_episodes=4,
        kl_bound=0.5,
        ess_fraction=0.5,
        init_std=0.25,
        normalize_observations=True,
        **extra,
    )
    for task, extra in (("Hopper-v5", {}), ("HalfCheetah-v5", {}), ("Walker2d-v5", {"alive_bonus_offset": -1}))
}


def crn_envs(entry: dict[str, Any]) -> int:
    """The envs an entry with common random numbers runs in process: one per episode of an iteration, probes included."""
    from sb3_vbppe.vbppe.vbppe import reward_model_argument

    extra = reward_model_argument(entry.get("reward_model"), {}).extra_episodes()
    episodes = int(entry["n_eval_episodes"])
    return int(entry["population_size"]) * episodes + (0 if extra is None else len(extra.rows) * episodes)


def zoo_entry(algo: str, task: str, packaged: bool = False) -> dict[str, Any]:
    """
    The hyperparameters of ``algo`` for ``task``: ours from the packaged files (:func:`sb3_vbppe.zoo.load_entry`; for
    ``vbppe`` on the tasks of :data:`VBPPE_0_3_ENTRIES`, the entry of 0.3.0 unless ``packaged``), ARS's from rl_zoo3's
    ``ars.yml`` (the ``-v4`` entry of a ``-v5`` task, else :data:`ARS_FALLBACK`), read the same way.
    """
    if algo in VARIANTS:
        base, overrides = VARIANTS[algo]
        overrides = dict(overrides)
        per_task = overrides.pop("per_task", {})  # task -> overrides of that task alone
        entry = {**zoo_entry(base, task), **overrides, **per_task.get(task, {})}
        if entry.get("common_random_numbers"):  # in process: one env per episode of an iteration, probes included
            entry["n_envs"] = crn_envs(entry)
        return entry
    if algo == "vbppe" and task in VBPPE_0_3_ENTRIES and not packaged:
        return dict(VBPPE_0_3_ENTRIES[task])
    if algo != "ars":
        from sb3_vbppe.zoo import load_entry

        return load_entry(algo, task)
    import rl_zoo3
    import yaml
    from torch import nn

    path = Path(rl_zoo3.__file__).parent / "hyperparams" / "ars.yml"
    entries = yaml.safe_load(path.read_text())
    entry = dict(entries.get(task.replace("-v5", "-v4"), entries[ARS_FALLBACK]))
    if isinstance(entry.get("policy_kwargs"), str):  # none of the MuJoCo entries has one; as load_entry reads it
        entry["policy_kwargs"] = eval(entry["policy_kwargs"], {"nn": nn, "dict": dict})
    return entry


def build(
    algo: str,
    task: str,
    seed: int,
    ray_workers: int = 0,
    ray_address: str | None = None,
    overrides: dict[str, Any] | None = None,
    packaged: bool = False,
) -> tuple[Any, Any]:
    """
    The model and its training VecEnv (a VecNormalize for ARS where the zoo has it), from the entry of ``task`` with
    ``overrides`` (e.g. a tuning trial's parameters) applied (with common random numbers, one env per episode of the
    overrides' iteration); ``packaged``: the packaged entry (:func:`zoo_entry`). With ``ray_workers > 0`` VBPPE and
    EPHE-RW get a :class:`~sb3_vbppe.distributed.RayEvaluator` of that many workers sharing the entry's ``n_envs``, and
    a one-env VecEnv for their spaces and ``predict``.
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    params = {**zoo_entry(algo, task, packaged), **(overrides or {})}
    params.pop("n_timesteps", None)
    n_envs = int(params.pop("n_envs", 1))
    if params.get("common_random_numbers") and ray_workers == 0:
        n_envs = crn_envs(params)  # in process: one env per episode of an iteration, the overrides' J and K included
    normalize = params.pop("normalize", None)
    policy = params.pop("policy")
    env = make_vec_env(task, n_envs=n_envs, seed=seed)
    if normalize:
        env = VecNormalize(env, **eval(normalize, {"dict": dict}))
    if algo == "ars":
        from sb3_contrib import ARS

        return ARS(policy, env, seed=seed, **params), env
    from sb3_vbppe import EPHERW, VBPPE

    if ray_workers > 0:
        from sb3_vbppe.distributed import RayEvaluator

        env.close()
        env = make_vec_env(task, n_envs=1, seed=seed)
        local = dict(include_dashboard=False, logging_level="ERROR", log_to_driver=False)
        params["evaluator"] = RayEvaluator(
            task,
            ray_workers,
            envs_per_worker=-(-n_envs // ray_workers),
            chunks_per_worker=4,
            address=ray_address,
            init_kwargs=None if ray_address is not None else local,
        )
    return {"vbppe": VBPPE, "ephe_rw": EPHERW}[_base(algo)](policy, env, seed=seed, **params), env


def _base(algo: str) -> str:
    """The algorithm a name runs: a variant's base (``vbppe``, ``ephe_rw``), else the name itself."""
    return VARIANTS[algo][0] if algo in VARIANTS else algo


def evaluate(
    model: Any, task: str, seed: int, train_env: Any, mean_policy: bool = False, episodes: int = EVAL_EPISODES
) -> tuple[float, float]:
    """Mean and std of the returns of ``episodes`` deterministic episodes, each from its own seed."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

    returns = []
    for episode in range(episodes):
        env: VecEnv = DummyVecEnv([lambda: gym.make(task)])
        if isinstance(train_env, VecNormalize):
            normalized = VecNormalize(env, training=False, norm_obs=train_env.norm_obs, norm_reward=False)
            normalized.obs_rms = train_env.obs_rms.copy()
            env = normalized
        env.seed(EVAL_SEED_OFFSET + 1000 * seed + episode)
        obs, done, total = env.reset(), False, 0.0
        while not done:
            if mean_policy:
                with model.policy.mean_parameters():
                    action, _ = model.predict(obs, deterministic=True)
            else:
                action, _ = model.predict(obs, deterministic=True)
            obs, reward, dones, _ = env.step(action)  # raw rewards (norm_reward=False)
            done = bool(dones[0])
            total += float(reward[0])
        returns.append(total)
        env.close()
    return float(np.mean(returns)), float(np.std(returns))


def run_one(job: tuple[str, str, int, int, int, int, Path, int, str | None]) -> str:
    """
    Train one (algorithm, task, seed) with evaluations and write its CSV, unless another runner process on the same
    folder has made it (or a name that makes the same run has) since this one listed its jobs, or is making it now
    (:func:`benchmarks._runs.claim`).
    """
    algo, task, seed, out = job[0], job[1], job[2], job[6]
    name = f"{algo}_{task}_seed{seed}.csv"
    with claim(out / "runs" / name) as mine:
        if not mine or name in made_runs(out):
            return f"{algo} {task} seed {seed}: skipped (made or being made by another process)"
        return _run_one(job)


def _run_one(job: tuple[str, str, int, int, int, int, Path, int, str | None]) -> str:
    """:func:`run_one`'s run."""
    algo, task, seed, budget, eval_every, episodes, out, ray_workers, ray_address = job
    from stable_baselines3.common.callbacks import BaseCallback

    th.set_num_threads(1)
    if algo in LINEAR_SEARCHES:
        model: Any = LINEAR_SEARCHES[algo](task, seed)
        env = model.env
    else:
        model, env = build(algo, task, seed, ray_workers if algo != "ars" else 0, ray_address)
    rows: list[dict[str, Any]] = []
    start = time.time()
    next_eval = [0]
    single_policy = algo in SINGLE_POLICY

    def record() -> None:
        u_star, spread = evaluate(model, task, seed, env, episodes=episodes)
        mean_policy = evaluate(model, task, seed, env, True, episodes)[0] if not single_policy else ""
        trace: dict[str, Any] = dict.fromkeys(TRACE_COLUMNS, "")
        if not single_policy:
            trace["entropy_per_param"] = model.search_distribution.entropy_per_param()
            last = model.last_iteration
            for key, value in ({} if last is None else last.step_diagnostics).items():
                trace[f"step_{key}"] = value
        rows.append(
            dict(
                timesteps=model.num_timesteps,
                eval_return=u_star,
                eval_std=spread,
                eval_mean_policy=mean_policy,
                wall_seconds=round(time.time() - start, 1),
                **{key: trace[key] for key in TRACE_COLUMNS},
            )
        )
        next_eval[0] += eval_every

    def due() -> None:
        """Evaluates at the first iteration start after every ``eval_every`` steps."""
        if model.num_timesteps >= next_eval[0]:
            record()

    class Evaluate(BaseCallback):
        """:func:`due` at every rollout start (iteration boundary)."""

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            due()

    if algo in LINEAR_SEARCHES:
        model.learn(budget, due)  # the same marks: at the first iteration start after each
    else:
        model.learn(budget, callback=Evaluate())
    record()
    if getattr(model, "evaluator", None) is not None:  # ARS and the anchors have none
        model.evaluator.close()  # the Ray actors; the local Ray instance stays for the process's next run
    env.close()
    path = out / "runs" / f"{algo}_{task}_seed{seed}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_rows(path, COLUMNS + TRACE_COLUMNS, rows)
    summary = f"{algo} {task} seed {seed}: {time.time() - start:.0f} s, final {rows[-1]['eval_return']:.1f}"
    if getattr(model, "stopped", None) is not None:  # pycma's termination report (the run went on to its budget)
        criteria, steps = model.stopped
        summary += f" (pycma stop {sorted(criteria)} at {steps} steps, ignored)"
    return summary


def random_scores(out: Path, episodes: int = 100) -> dict[str, float]:
    """Mean return of a uniformly random policy per task (cached in ``random_scores.csv``)."""
    import gymnasium as gym

    path = out / "random_scores.csv"
    scores: dict[str, float] = {}
    if path.exists():
        with open(path) as file:
            scores = {row["task"]: float(row["random"]) for row in csv.DictReader(file)}
        if all(task in scores for task in TASKS):
            return scores
    for task in (t for t in TASKS if t not in scores):
        env = gym.make(task)
        env.action_space.seed(0)
        total = 0.0
        for episode in range(episodes):
            env.reset(seed=EVAL_SEED_OFFSET - 1 - episode)
            done = False
            while not done:
                _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
                total += float(reward)
                done = terminated or truncated
        scores[task] = total / episodes
    out.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["task", "random"])
        writer.writerows(scores.items())
    return scores


def finals_from_log(text: str) -> list[tuple[str, str, int, float, int]]:
    """
    ``(algo, task, seed, final score, wall seconds)`` of every run a ``run.log`` of this benchmark reports as done, the
    last report of a run winning, except in sections whose ``#`` heading says their runs are "not in the table" (the
    log of issue 11 has one such section, and its InvertedDoublePendulum runs of VBPPE were rerun with the tuned entry,
    the section saying "tuned entry"; for those the tuned entry's report is kept).
    """
    import re

    finals: dict[tuple[str, str, int], tuple[float, int]] = {}
    section = ""
    for line in text.splitlines():
        if line.startswith("#"):
            section = line
            continue
        match = re.match(r"done: (\S+) (\S+) seed (\d+): (\d+) s, final (-?[\d.]+)", line)
        if match is None or "not in the table" in section:
            continue
        key = (match[1], match[2], int(match[3]))
        retuned = match[1] == "vbppe" and match[2] == "InvertedDoublePendulum-v5"
        if key in finals and retuned and "tuned entry" not in section:
            continue
        finals[key] = (float(match[5]), int(match[4]))
    return [(*key, *value) for key, value in sorted(finals.items())]


#: Final scores of runs whose curves are not kept (``algo,task,seed,final,wall_seconds``): a results folder may carry
#: them in this file, and the report uses them where it has no curve of that run (final-score tables only).
RECORDED_FINALS = "recorded_finals.csv"


def import_log(out: Path, log: Path) -> None:
    """Write the final scores that ``log`` (a ``run.log`` of this benchmark) reports into ``out``'s recorded finals."""
    columns = ["algo", "task", "seed", "final", "wall_seconds"]
    rows = [dict(zip(columns, row, strict=True)) for row in finals_from_log(log.read_text())]
    write_rows(out / RECORDED_FINALS, columns, rows)


def load_runs(
    out: Path, compare: list[Path] | None = None, compare_algos: tuple[str, ...] = ("vbppe", "ephe_rw", "ars")
) -> dict[tuple[str, str], list[dict[str, np.ndarray]]]:
    """
    Each (algorithm, task)'s runs, seeds in order: the curves in ``runs/``, else the folder's recorded finals; then,
    for the (algorithm, task) pairs of ``compare_algos`` that ``out`` has no runs of, those of the ``compare``
    folders (the first folder that has any), e.g. issue 23's ARS and VBPPE runs beside issue 33's sep-CMA-ES.
    """
    runs = _load_folder(out)
    for folder in compare or []:
        for key, seeds in _load_folder(folder).items():
            if key[0] in compare_algos and key not in runs:
                runs[key] = seeds
    return {key: runs[key] for algo in ALGOS for task in TASKS if (key := (algo, task)) in runs}


def run_files(out: Path) -> dict[str, str]:
    """The run files of a results folder by name: ``runs/*.csv`` and those packed in its ``runs.tar.xz``."""
    texts = {name: data.decode() for name, data in archived_files(out, "runs").items()}
    texts |= {path.name: path.read_text() for path in (out / "runs").glob("*_seed*.csv")}
    return texts


def made_runs(out: Path) -> set[str]:
    """
    The run file names a rerun skips: those in ``runs/`` and the packed ``runs.tar.xz`` (:func:`run_files`), and those
    that another name making the same run has made (:func:`twin_files`).
    """
    done = set(run_files(out))
    return done | set(twin_files({name: "" for name in done}))


def twin_files(texts: dict[str, str], names: set[str] | None = None) -> dict[str, str]:
    """
    The run files that ``texts`` (name -> text) holds under another name that makes the same run (:func:`same_runs`),
    by the names of ``names`` (all names when ``None``) they stand for; a name's own file is never replaced.
    """
    twins = same_runs()
    found: dict[str, str] = {}
    for name, text in texts.items():
        algo, task, seed = _split_run_name(name)
        for other in twins.get((algo, task), ()):
            twin = f"{other}_{task}_seed{seed}.csv"
            if twin not in texts and (names is None or other in names):
                found.setdefault(twin, text)
    return found


def _split_run_name(name: str) -> tuple[str, str, int]:
    """``(algo, task, seed)`` of a run file's name ``<algo>_<task>_seed<s>.csv`` (``("", "", -1)`` if not one)."""
    for task in TASKS:
        head, sep, tail = name.partition(f"_{task}_seed")
        if sep and tail.endswith(".csv") and tail[: -len(".csv")].isdigit():
            return head, task, int(tail[: -len(".csv")])
    return "", "", -1


@functools.cache
def same_runs() -> dict[tuple[str, str], tuple[str, ...]]:
    """
    ``(algo, task) -> others``: the other VBPPE and EPHE-RW names (the base algorithms and :data:`VARIANTS`) whose
    class and entry (:func:`zoo_entry`) on ``task`` are ``algo``'s, so that their run of a seed is ``algo``'s, bit for
    bit. E.g. ``vbppe_ars_clipup_tuned`` is ``vbppe_ars_clipup_s02`` on Hopper-v5 and Walker2d-v5: the runner makes
    such a run once and the report shows it under every name that has runs of its own (:func:`twin_files`).
    """
    names = ("vbppe", "ephe_rw", *VARIANTS)
    twins: dict[tuple[str, str], tuple[str, ...]] = {}
    for task in TASKS:
        keys = {name: _run_key(name, task) for name in names}
        for name in names:
            others = tuple(other for other in names if other != name and keys[other] == keys[name])
            if others:
                twins[name, task] = others
    return twins


def packaged_names(algo: str, task: str) -> tuple[str, ...]:
    """
    The names of this benchmark whose class and entry on ``task`` are the packaged entry of ``algo`` (``vbppe`` or
    ``ephe_rw``): ``algo`` itself, or the variants the packaged entry was taken from (e.g. ``vbppe_ars_clipup_s02`` and
    ``vbppe_ars_clipup_tuned`` on Hopper-v5, one of :data:`VBPPE_0_3_ENTRIES`'s tasks).

    :raises ValueError: if no name has that entry
    """
    from sb3_vbppe.zoo import load_entry

    packaged = (algo, load_entry(algo, task))
    names = tuple(name for name in (algo, *VARIANTS) if _run_key(name, task) == packaged)
    if not names:
        raise ValueError(f"no name of benchmarks.mujoco runs the packaged {algo} entry of {task}")
    return names


def _run_key(name: str, task: str) -> tuple[str, dict[str, Any]]:
    """What a name's run of ``task`` is made of: its class (:func:`_base`) and its entry (:func:`zoo_entry`)."""
    return _base(name), zoo_entry(name, task)


def packaged_runs(folders: Sequence[Path]) -> dict[tuple[str, str], list[dict[str, np.ndarray]]]:
    """
    ``(algo, task) -> runs`` of the packaged VBPPE and EPHE-RW entries and ARS's zoo entry: each from the runs of a
    name that runs that entry (:func:`packaged_names`) in the first of ``folders`` (those that exist) that has them.
    """
    runs: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    for folder in folders:
        if folder.exists():
            for key, seeds in load_runs(folder).items():
                runs.setdefault(key, seeds)
    found: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    for algo in ("vbppe", "ephe_rw", "ars"):
        for task in TASKS:
            names = ("ars",) if algo == "ars" else packaged_names(algo, task)
            name = next((name for name in names if (name, task) in runs), None)
            if name is not None:
                found[algo, task] = runs[name, task]
    return found


def _load_folder(out: Path) -> dict[tuple[str, str], list[dict[str, np.ndarray]]]:
    """:func:`load_runs` of one folder."""
    recorded: dict[tuple[str, str, int], tuple[float, float]] = {}
    if (out / RECORDED_FINALS).exists():
        with open(out / RECORDED_FINALS) as file:
            for row in csv.DictReader(line for line in file if not line.startswith("#")):
                recorded[row["algo"], row["task"], int(row["seed"])] = (float(row["final"]), float(row["wall_seconds"]))
    runs: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    texts = run_files(out)
    # a name with runs of its own here also shows its twins' runs of the tasks it has none of (not every variant
    # that happens to equal a run's entry on one task: those would be rows of a partial algorithm)
    texts |= twin_files(texts, {_split_run_name(name)[0] for name in texts})
    for algo in ALGOS:
        for task in TASKS:
            for seed in range(200):
                name = f"{algo}_{task}_seed{seed}.csv"
                if name in texts:
                    rows = list(csv.DictReader(io.StringIO(texts[name])))
                    data = {c: np.array([float(r[c]) if r[c] != "" else np.nan for r in rows]) for c in COLUMNS}
                elif (algo, task, seed) in recorded:
                    final, seconds = recorded[algo, task, seed]
                    data = dict(
                        timesteps=np.array([float(TASKS[task])]),
                        eval_return=np.array([final]),
                        eval_std=np.array([np.nan]),
                        eval_mean_policy=np.array([np.nan]),
                        wall_seconds=np.array([seconds]),
                    )
                else:
                    continue
                runs.setdefault((algo, task), []).append(data)
    return runs


def report(
    out: Path,
    random_episodes: int = 100,
    reps: int = BOOTSTRAP_REPS,
    compare: list[Path] | None = None,
    compare_algos: tuple[str, ...] = ("vbppe", "ephe_rw", "ars"),
) -> str:
    """
    The results table (and the figures) of the runs in ``out`` (and those :func:`load_runs` takes from ``compare``);
    ``reps`` bootstrap resamples per interval.
    """
    runs = load_runs(out, compare, compare_algos)
    if not runs:
        return "no runs yet"
    random = random_scores(out, random_episodes)
    lines = [
        "| task | env steps (median run) | algorithm | seeds | final score: IQM [95% CI] | mean [95% CI] "
        "| mean-parameter policy (mean) |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    present = [algo for algo in ALGOS if any((algo, task) in runs for task in TASKS)]
    finals: dict[str, dict[str, np.ndarray]] = {algo: {} for algo in present}
    for task in TASKS:
        for algo in present:
            seeds = runs.get((algo, task), [])
            if not seeds:
                continue
            budget = float(np.median([d["timesteps"][-1] for d in seeds]))  # the runs' own (--budget), not TASKS'
            final = np.array([[d["eval_return"][-1]] for d in seeds])
            finals[algo][task] = final
            (iqm, iqm_low, iqm_high), (mean, mean_low, mean_high) = interval_estimates(final, reps)
            mean_policy = "-"
            if algo not in SINGLE_POLICY and not any(np.isnan(d["eval_mean_policy"][-1]) for d in seeds):
                mean_policy = f"{np.mean([d['eval_mean_policy'][-1] for d in seeds]):.1f}"
            lines.append(
                f"| {task} | {budget:.0e} | {algo} | {len(seeds)} | {iqm:.1f} [{iqm_low:.1f}, {iqm_high:.1f}] | "
                f"{mean:.1f} [{mean_low:.1f}, {mean_high:.1f}] | {mean_policy} |"
            )
    # Aggregate over the tasks every algorithm has runs of, with normalised scores; then, if some algorithms have runs
    # of every task, over all tasks for those.
    common = [t for t in TASKS if all(t in finals[a] for a in present)]
    if common:
        aggregate_lines, scores = _aggregate(finals, present, common, random, reps)
        lines += aggregate_lines
        figures(runs, scores, random, out, reps)
    complete = [a for a in present if all(t in finals[a] for t in TASKS)]
    if complete and len(common) < len(TASKS):
        lines += _aggregate(finals, complete, list(TASKS), random, reps)[0]
    lines += ["", "Random-policy scores (100 episodes): " + ", ".join(f"{t} {s:.1f}" for t, s in random.items())]
    return "\n".join(lines)


def interval_estimates(scores: np.ndarray, reps: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """
    ``(IQM, low, high), (mean, low, high)`` of ``scores`` (``(seeds, tasks)``, or ``(seeds, 1)`` for one task), the
    95% stratified-bootstrap CIs of rliable. Its bootstrap draws from numpy's global generator, seeded here
    (:data:`BOOTSTRAP_SEED`) for every call: an interval depends on its own scores alone, not on which rows or
    algorithms a page shows before it.
    """
    from rliable import library as rly
    from rliable import metrics

    aggregate = lambda x: np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])  # noqa: E731
    np.random.seed(BOOTSTRAP_SEED)
    point, ci = rly.get_interval_estimates({"x": scores}, aggregate, reps=reps)
    return (point["x"][0], ci["x"][0, 0], ci["x"][1, 0]), (point["x"][1], ci["x"][0, 1], ci["x"][1, 1])


def packaged_report(folders: Sequence[Path], reps: int = BOOTSTRAP_REPS) -> str:
    """
    The aggregate table of the packaged entries (VBPPE's and EPHE-RW's, each task's from the runs of the name that
    runs it, :func:`packaged_names`) and ARS's zoo entry over all tasks, from the first of ``folders`` that has each
    name's runs of a task (``--packaged``).
    """
    runs = packaged_runs(folders)
    finals: dict[str, dict[str, np.ndarray]] = {}
    missing: list[str] = []
    for algo in ("vbppe", "ephe_rw", "ars"):
        tasks = {t: np.array([[d["eval_return"][-1]] for d in runs[algo, t]]) for t in TASKS if (algo, t) in runs}
        if len(tasks) == len(TASKS):
            finals[algo] = tasks
        else:
            missing.append(f"{algo} (no runs of {', '.join(t for t in TASKS if t not in tasks)})")
    if not finals:
        return "no packaged entry has runs of every task"
    lines = _aggregate(finals, list(finals), list(TASKS), random_scores(folders[0]), reps)[0]
    if missing:
        lines.append(f"\nNot in the aggregate: {'; '.join(missing)}.")
    return "\n".join(lines).lstrip("\n")


def _aggregate(
    finals: dict[str, dict[str, np.ndarray]], algos: list[str], tasks: list[str], random: dict[str, float], reps: int
) -> tuple[list[str], dict[str, np.ndarray]]:
    """The normalised-score aggregate table of ``algos`` over ``tasks`` (the first seeds all of them have)."""
    n_seeds = min(finals[a][t].shape[0] for a in algos for t in tasks)

    def normalised(algo: str) -> np.ndarray:
        return np.array(
            [(finals[algo][t][:n_seeds, 0] - random[t]) / (REFERENCE_SCORES[t] - random[t]) for t in tasks]
        ).T  # (seeds, tasks)

    scores = {algo: normalised(algo) for algo in algos}
    references = ", ".join(f"{t} {REFERENCE_SCORES[t]:g}" for t in tasks)
    lines = [
        "",
        f"Aggregate over {', '.join(tasks)} (the first {n_seeds} seeds of each), scores normalised per task as "
        f"`(score - random) / (reference - random)` with the random-policy scores below and the references "
        f"{references} (the zoo's ARS table; for InvertedDoublePendulum its largest possible return; for Walker2d "
        f"the zoo's published ARS agent):",
        "",
        "| algorithm | IQM [95% CI] | mean [95% CI] |",
        "|---|---:|---:|",
    ]
    for algo in algos:
        (iqm, iqm_low, iqm_high), (mean, mean_low, mean_high) = interval_estimates(scores[algo], reps)
        lines.append(f"| {algo} | {iqm:.3f} [{iqm_low:.3f}, {iqm_high:.3f}] | {mean:.3f} [{mean_low:.3f}, {mean_high:.3f}] |")
    return lines, scores


def performance_profile_figure(scores: dict[str, np.ndarray], reps: int = BOOTSTRAP_REPS) -> Any:
    """rliable's performance profile of the normalised ``scores`` (algorithm -> ``(seeds, tasks)``), with a legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly
    from rliable import plot_utils

    thresholds = np.linspace(0.0, 1.5, 61)
    profiles, profile_cis = rly.create_performance_profile(scores, thresholds, reps=reps)
    fig, ax = plt.subplots(figsize=(6, 4))
    plot_utils.plot_performance_profiles(
        profiles, thresholds, performance_profile_cis=profile_cis, ax=ax, xlabel=r"normalised score $\tau$"
    )
    ax.legend()  # the profile lines carry their algorithm's label; the CI bands have none
    fig.tight_layout()
    return fig


def figures(
    runs: dict, scores: dict[str, np.ndarray], random: dict[str, float], out: Path, reps: int = BOOTSTRAP_REPS
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly
    from rliable import metrics

    np.random.seed(BOOTSTRAP_SEED)  # the figures' bootstrap bands: the same each time
    fig = performance_profile_figure(scores, reps)
    fig.savefig(out / "performance_profile.png", dpi=100)
    plt.close(fig)

    tasks = [t for t in TASKS if any((a, t) in runs for a in ALGOS)]
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        ends = [d["timesteps"][-1] for a in ALGOS for d in runs.get((a, task), []) if len(d["timesteps"]) > 1]
        grid = np.linspace(0, min(ends, default=TASKS[task]), EVAL_POINTS + 1)  # no curve extrapolated
        for algo in ALGOS:
            seeds = [d for d in runs.get((algo, task), []) if len(d["timesteps"]) > 1]  # recorded finals: no curve
            if not seeds:
                continue
            curves = np.array([np.interp(grid, d["timesteps"], d["eval_return"]) for d in seeds])  # (seeds, points)
            iqm, ci = rly.get_interval_estimates(
                {algo: curves[:, None, :]},
                lambda x: np.array([metrics.aggregate_iqm(x[:, :, j]) for j in range(x.shape[-1])]),
                reps=max(reps // 4, 1),  # one interval per curve point: fewer resamples each
            )
            ax.plot(grid, iqm[algo], label=f"{algo} ({len(seeds)} seeds)")
            ax.fill_between(grid, ci[algo][0], ci[algo][1], alpha=0.2)
        ax.set_title(task)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # a task whose runs kept no curves (recorded finals only) has no lines
            ax.legend(fontsize=8)
    axes[0][0].set_ylabel("return (IQM over seeds, 95% CI)")
    fig.tight_layout()
    fig.savefig(out / "sample_efficiency.png", dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=SEEDS)
    parser.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1 (tuning: 100)")
    parser.add_argument("--budget", type=int, default=None, help="env steps of every run (default: each task's budget)")
    parser.add_argument("--algos", nargs="*", default=["vbppe", "ephe_rw", "ars"], choices=list(ALGOS))
    parser.add_argument("--tasks", nargs="*", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument(
        "--import-log",
        type=Path,
        default=None,
        help=f"write the final scores a run.log reports into the output folder's {RECORDED_FINALS}, then report",
    )
    parser.add_argument("--smoke", action="store_true", help="2,000 steps per run, 1 seed, 2 evaluations of 1 episode")
    parser.add_argument("--ray-workers", type=int, default=0, help="VBPPE/EPHE-RW episodes on this many Ray workers")
    parser.add_argument("--ray-address", default=None, help="the Ray cluster to use (default: a local instance)")
    parser.add_argument(
        "--compare",
        type=Path,
        nargs="*",
        default=[],
        help="the report also shows these folders' runs of --compare-algos where the output folder has none",
    )
    parser.add_argument(
        "--order",
        choices=["seeds", "tasks"],
        default="seeds",
        help="seeds: seed 0 of every task and algorithm first (balanced seeds if interrupted); tasks: all seeds of the "
        "first --tasks task before the next",
    )
    parser.add_argument("--compare-algos", nargs="*", default=["vbppe", "ephe_rw", "ars"], choices=list(ALGOS))
    parser.add_argument(
        "--packaged",
        type=Path,
        nargs="*",
        default=None,
        help="print the aggregate of the packaged entries and ARS's from these folders' runs (nothing run), then stop",
    )
    args = parser.parse_args(argv)
    if args.packaged:
        print(packaged_report(args.packaged))
        return
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.ray_workers < 0:
        parser.error(f"--ray-workers must be >= 0 (0: in-process), got {args.ray_workers}")
    if args.ray_workers > 0 and args.workers > 1 and args.ray_address is None:
        parser.error("--ray-workers with --workers > 1 needs --ray-address: each run process would start its own Ray")
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only (inherited by the runs)
    out = args.output
    if args.import_log is not None:
        import_log(out, args.import_log)
    if not args.report_only and args.import_log is None:
        budget_of = (lambda task: 2_000) if args.smoke else (lambda task: args.budget or TASKS[task])
        points, episodes = (2, 1) if args.smoke else (EVAL_POINTS, EVAL_EPISODES)
        ray = (args.ray_workers, args.ray_address)
        seeds = range(args.first_seed, args.first_seed + (1 if args.smoke else args.seeds))
        order = [(s, t) for s in seeds for t in args.tasks]
        if args.order == "tasks":
            order = [(s, t) for t in args.tasks for s in seeds]
        done = made_runs(out)
        jobs = [
            (algo, task, seed, budget_of(task), max(budget_of(task) // points, 1), episodes, out, *ray)
            for seed, task in order
            for algo in args.algos
            if f"{algo}_{task}_seed{seed}.csv" not in done
        ]
        run_all(jobs, run_one, args.workers)
    compare = (args.compare, tuple(args.compare_algos))
    text = report(out, 3, SMOKE_REPS, *compare) if args.smoke else report(out, 100, BOOTSTRAP_REPS, *compare)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(text + "\n")
    if out.resolve() == RESULTS:  # the issue-11 study's page; other folders have their own, hand-written pages
        (out.parent / f"{out.name}.md").write_text(summary_page(out, text))
    print(text)


def verdict_line(runs: dict[tuple[str, str], list[dict[str, np.ndarray]]], ours: str = "vbppe", other: str = "ars") -> str:
    """
    The page's verdict: on how many of the tasks both have runs of ``ours``'s IQM of final scores is at least
    ``other``'s, and which (the IQM of :func:`report`'s table: the mean of the middle half of the seeds).
    """
    from scipy import stats

    def iqm(algo: str, task: str) -> float:
        return float(stats.trim_mean([d["eval_return"][-1] for d in runs[algo, task]], 0.25))

    tasks = [t for t in TASKS if (ours, t) in runs and (other, t) in runs]
    if not tasks:
        return f"**Verdict:** no task has runs of both {ours} and {other} yet."
    won = [t for t in tasks if iqm(ours, t) >= iqm(other, t)]
    named = ", ".join(won) if won else "none"
    return f"**Verdict:** {ours}'s IQM is at least {other}'s on {len(won)} of {len(tasks)} tasks ({named})."


def summary_page(out: Path, table: str) -> str:
    """The results page beside the folder (``results/mujoco.md``): how the runs were made, how many finished, the table."""
    import platform

    runs = load_runs(out)
    finished = sum(len(seeds) for seeds in runs.values())
    verdict = verdict_line(runs)
    seconds = sum(float(d["wall_seconds"][-1]) for seeds in runs.values() for d in seeds)
    expected = len({a for a, _ in runs}) * len({t for _, t in runs}) * SEEDS
    minutes = {key: [float(d["wall_seconds"][-1]) / 60 for d in seeds] for key, seeds in runs.items() if seeds}
    slowest = sorted(minutes, key=lambda key: -float(np.median(minutes[key])))[:2]
    longest = ", ".join(f"{a} on {t} ({min(minutes[a, t]):.0f}-{max(minutes[a, t]):.0f} min)" for a, t in slowest)
    return "\n".join(
        [
            "# MuJoCo locomotion: VBPPE and EPHE-RW against ARS (issue 11)",
            "",
            verdict,
            "",
            "Command: `python -m benchmarks.mujoco --workers 2` (resumable: a rerun skips finished runs), then "
            "`python -m benchmarks.mujoco --report-only` for this page.",
            f"Machine: {platform.platform()}, {platform.machine()}, Python {platform.python_version()}; "
            f"page written {time.strftime('%Y-%m-%d %H:%M')}.",
            f"Finished runs: **{finished} of {expected}** (algorithms x tasks x seeds {', '.join(map(str, range(SEEDS)))}; "
            "the table's seeds column says where fewer finished), "
            f"{seconds / 3600:.1f} h of single-process time in all (each run's own wall time), so about "
            f"{seconds / 3600 / 2:.1f} h of wall-clock time for the whole command with `--workers 2` on this 2-core "
            f"machine. Longest runs: {longest}.",
            "Protocol and hyperparameters: the docstring of `benchmarks/mujoco.py`. Our entries are hand-set, except "
            "VBPPE's InvertedDoublePendulum-v5 entry, tuned by a 3-seed study (`results/tuning/README.md`; its "
            "hand-set predecessor scored IQM 3300.3 [223.6, 9041.1] on the same 5 seeds). Unlike ARS's, our "
            "Hopper-v5 entries have no `alive_bonus_offset` (their yml comments say why; seed-0 runs with it, not in "
            "the table: VBPPE 629.7, EPHE-RW 153.5). Evaluation: 10 fresh deterministic episodes, 20 times per run; "
            "the table uses each run's last evaluation.",
            "",
            table,
            "",
            f"![performance profile]({out.name}/performance_profile.png)",
            f"![IQM return against env steps]({out.name}/sample_efficiency.png)",
            "",
        ]
    )


if __name__ == "__main__":
    main()
