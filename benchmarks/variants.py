"""
Named settings of the Pendulum protocol (:mod:`benchmarks.sample_efficiency`): a variant's name maps to an algorithm
and its constructor arguments beyond the paper's. ``--variants vbppe_pooled_noise_j52`` trains the entry of that name.

Reward models and step controls are written as their ``repr`` (as a hyperparameter file writes them; the algorithm
reads them back, :func:`sb3_vbppe.vbppe.reward_models.parse_reward_model`). ``recorded_as`` names the runs of the
same setting recorded before 0.3.0 under the older token spelling (``benchmarks.research.variant_tokens``), which the
results pages cite and which still run.
"""

from __future__ import annotations

from typing import Any

#: The Pendulum setting that did best over 1e7 steps (``results/reward_model.md``): one episode per candidate, J = 52,
#: a larger step, common random numbers and 3% of the noise variance of four probe episodes per iteration.
PENDULUM_BEST: dict[str, Any] = dict(
    population_size=52,
    n_eval_episodes=1,
    ess_fraction=0.3,
    kl_bound=1.0,
    common_random_numbers=True,
    reward_model="PooledNoise(probes=4, pool=10, scale=0.03)",
)

#: name -> ``{"algo": "vbppe" | "ephe_rw", "recorded_as": <older name> (optional), **constructor arguments}``
VARIANTS: dict[str, dict[str, Any]] = {
    "vbppe_paper": dict(algo="vbppe", recorded_as="vbppe_J26_K26"),
    "ephe_rw_paper": dict(algo="ephe_rw", min_std=1e-3, recorded_as="ephe_rw_J26_K26"),
    "vbppe_k13": dict(algo="vbppe", n_eval_episodes=13, recorded_as="vbppe_J26_K13"),
    "vbppe_own_return_j26": dict(
        algo="vbppe",
        n_eval_episodes=1,
        common_random_numbers=True,
        reward_model="SampleMean()",
        recorded_as="vbppe_J26_K1_R0_Gnone_C",
    ),
    "vbppe_own_return_j52": dict(
        algo="vbppe",
        population_size=52,
        n_eval_episodes=1,
        ess_fraction=0.3,
        common_random_numbers=True,
        reward_model="SampleMean()",
        recorded_as="vbppe_J52_K1_R0_Gnone_C_E0.3",
    ),
    "vbppe_pooled_noise_j52": dict(
        algo="vbppe", **PENDULUM_BEST, recorded_as="vbppe_J52_K1_R0_Gindependent_C_E0.3_D1_P4_V0.03_U10"
    ),
    # Issue 33: the step controls on the best setting.
    "vbppe_pooled_noise_j52_csa": dict(algo="vbppe", **PENDULUM_BEST, step_control="CumulativeStepSize()"),
    "vbppe_pooled_noise_j52_csa_d4": dict(
        algo="vbppe", **PENDULUM_BEST, step_control="CumulativeStepSize(damping_factor=4.0)"
    ),
    "vbppe_pooled_noise_j52_csa_d2": dict(
        algo="vbppe", **PENDULUM_BEST, step_control="CumulativeStepSize(damping_factor=2.0)"
    ),
    "vbppe_pooled_noise_j52_csa_d8": dict(
        algo="vbppe", **PENDULUM_BEST, step_control="CumulativeStepSize(damping_factor=8.0)"
    ),
    "vbppe_pooled_noise_j52_csa_d16": dict(
        algo="vbppe", **PENDULUM_BEST, step_control="CumulativeStepSize(damping_factor=16.0)"
    ),
    "vbppe_pooled_noise_j52_clipup": dict(algo="vbppe", **PENDULUM_BEST, step_control="ClipUpStep(max_speed=5.0)"),
}
#: Issue 33, third round: ClipUp's step with the width held at ``init_std`` (``scale_rate=0``, as ARS and PGPE hold
#: theirs; it took Hopper's linear policy past its plateau) or moved a tenth of the way to eq. (6)'s each iteration,
#: on the best setting: ``vbppe_pooled_noise_j52_clipup_s<max_speed>_w<init_std>_r<scale_rate>``.
PENDULUM_CLIPUP_GRID = {"max_speed": (1.0, 3.0, 10.0), "init_std": (0.3, 1.0), "scale_rate": (0.0, 0.1)}
for _speed in PENDULUM_CLIPUP_GRID["max_speed"]:
    for _std in PENDULUM_CLIPUP_GRID["init_std"]:
        for _rate in PENDULUM_CLIPUP_GRID["scale_rate"]:
            VARIANTS[f"vbppe_pooled_noise_j52_clipup_s{_speed:g}_w{_std:g}_r{_rate:g}"] = dict(
                algo="vbppe",
                **PENDULUM_BEST,
                init_std=_std,
                step_control=f"ClipUpStep(max_speed={_speed!r}, scale_rate={_rate!r})",
            )


def named_settings(name: str) -> tuple[str, dict[str, Any]] | None:
    """``(algo, constructor arguments)`` of a named variant (``None``: no such name)."""
    if name not in VARIANTS:
        return None
    entry = dict(VARIANTS[name])
    algo = entry.pop("algo")
    entry.pop("recorded_as", None)
    return algo, entry
