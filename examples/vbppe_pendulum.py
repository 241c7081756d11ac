"""VBPPE with the paper's settings on Pendulum-v1 (every argument below is its default), evaluated as in Table I."""

from sb3_vbppe import VBPPE, NormalGammaPrior
from sb3_vbppe.envs import evaluate_pendulum, make_vec_pendulum

model = VBPPE(
    "MlpPolicy",
    make_vec_pendulum(26 * 26, seed=0),
    population_size=26,  # J candidate parameter vectors per iteration
    n_eval_episodes=26,  # K episodes per candidate
    kl_bound=0.5,
    ess_fraction=0.5,
    init_std=1.0,
    ensemble_size=32,  # members of the acting ensemble u*
    prior=NormalGammaPrior(),  # the paper's reference prior of the mean reward
    eq6_scale="results",  # the reading of eq. 6 that reproduces the paper's results
    policy_kwargs=dict(net_arch=[40, 40]),
    seed=0,
)
model.learn(total_timesteps=1000 * 135_200)  # the paper's 1000 iterations
returns = evaluate_pendulum(model, n_episodes=100, seed=1)
print(f"u*: {returns.mean():.1f}, entropy per parameter: {model.search_distribution.entropy_per_param():.3f}")
print(model.last_iteration.ess, model.last_iteration.kl)  # what the last iteration's temperature solve did
