"""
Hyperparameter search with several seeds per trial: the zoo's samplers, an objective that averages seeds.

The zoo's ``-optimize`` trains one seed per trial, and on MuJoCo one seed says little (a Hopper setting that scored
1360 on its tuning seed scored 293 and 235 on two others, ``results/tuning/README.md``). Here every trial trains the
packaged entry of ``--env`` with the sampled parameters (:mod:`sb3_vbppe.zoo.samplers`, the same search space as
``-optimize``) on each of ``--seeds`` in turn for ``--steps`` env steps, evaluates ``--eval-episodes`` deterministic
episodes of the ensemble policy (:func:`benchmarks.mujoco.evaluate`) as it stood at the last iteration boundary
within ``--steps`` (``--score``, :data:`SCORES`), and reports the mean over seeds. The
running mean is reported after each seed, so the median pruner can stop a trial after its first seeds.

The study lives in an Optuna database, so an interrupted search resumes with the same command (a trial cut off
mid-way is left ``RUNNING`` and not counted); ``--trials`` is the total wanted. At the end its trials are written
beside the database as ``<study>_trials.csv`` (Optuna's ``trials_dataframe()`` and an ``intermediate_values``
column), the table that ``benchmarks/results/tuning`` keeps instead of the database. Use seeds other than the benchmark's
evaluation seeds (0-4).

``--enqueue-entry`` first adds the packaged entry itself as a trial (if the study has no trial with its parameters),
never pruned, so that the study says whether tuning beat the hand-set entry on the same seeds. ``--enqueue JSON``
adds a trial of given raw parameters (e.g. a setting modelled on another algorithm's entry), pruned as any other.

    python -m benchmarks.tune --algo vbppe --env Hopper-v5 --trials 20 --steps 1000000 --seeds 101 102 103 \\
        --storage sqlite:///benchmarks/results/tuning/vbppe_hopper_3seeds.db --study vbppe_hopper_3seeds
"""

from __future__ import annotations

import argparse
import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

#: What a trial scores: ``within-budget`` (the default since 2026-12-24) evaluates the model as it stood at the last
#: iteration boundary at or before ``--steps``; ``final`` evaluates it after ``learn(steps)``, whose last iteration
#: crosses the budget. With few long iterations the two differ: the tuned MountainCarContinuous-v0 entry (iterations
#: of up to 182 episodes of 999 steps) was chosen on ``final`` and solves the task in 2 of 5 evaluation seeds only in
#: the iteration that crosses the budget (``results/zoo_table.md``). Studies made before that date scored ``final``.
SCORES = ("within-budget", "final")


def train_and_score(
    algo: str, env_id: str, params: dict[str, Any], seed: int, steps: int, episodes: int, score: str = "within-budget"
) -> float:
    """Train the entry of ``env_id`` with ``params`` on ``seed`` for ``steps`` steps; mean return of the ensemble.

    :param score: one of :data:`SCORES`: the model at the last iteration boundary within ``steps``, or after ``learn``.
    """
    if score not in SCORES:
        raise ValueError(f"score must be one of {SCORES}, not {score!r}")
    from benchmarks.mujoco import build, evaluate

    model, env = build(algo, env_id, seed, overrides=params, packaged=True)
    snapshot = WithinBudget(steps) if score == "within-budget" else None
    model.learn(steps, callback=snapshot)
    if snapshot is not None and model.num_timesteps > steps:
        model = snapshot.restore(model, env)
    mean, _ = evaluate(model, env_id, seed, env, episodes=episodes)
    env.close()
    return mean


class WithinBudget(BaseCallback):
    """A callback that keeps the model as it stood at the last iteration start with ``num_timesteps <= budget``.

    The model is saved (``model.save`` to memory) at every iteration start within the budget; :meth:`restore` loads
    the last such save, so the state is exactly the one that the iteration crossing the budget started from.
    """

    def __init__(self, budget: int) -> None:
        super().__init__()
        self.budget = budget
        self.saved: io.BytesIO | None = None
        self.saved_at = -1  # num_timesteps of the last save

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps <= self.budget:
            self.saved = io.BytesIO()
            self.model.save(self.saved)
            self.saved_at = self.model.num_timesteps

    def _on_step(self) -> bool:
        return True

    def restore(self, model: Any, env: Any) -> Any:
        """The last saved model, loaded with ``env``."""
        if self.saved is None:
            raise RuntimeError("no iteration started within the budget")
        self.saved.seek(0)
        return type(model).load(self.saved, env=env)


def _step_control_params(step_control: Any) -> dict[str, Any]:
    """An entry's ``step_control`` as raw parameters of the search space (``"none"``, ``"csa"`` or ``"clipup"``)."""
    from sb3_vbppe.common.step_control import ClipUpStep, CumulativeStepSize, parse_step_control

    if step_control is None:
        return {"step_control": "none"}
    control = parse_step_control(step_control) if isinstance(step_control, str) else step_control
    if isinstance(control, CumulativeStepSize):
        return {"step_control": "csa", "csa_damping": control.damping_factor, "csa_scale_rate": control.scale_rate}
    # the search space has ClipUp's largest step and a held width or eq. (6)'s, with its default step size and momentum
    if (
        isinstance(control, ClipUpStep)
        and control.scale_rate in (0.0, 1.0)
        and control == ClipUpStep(control.max_speed, scale_rate=control.scale_rate)
    ):
        hold = control.scale_rate == 0.0
        return {"step_control": "clipup", "clipup_max_speed": control.max_speed, "clipup_hold_width": hold}
    raise ValueError(f"the entry's step control {control!r} is not in the search space")


def entry_params(algo: str, env_id: str) -> dict[str, Any]:
    """The packaged entry of ``env_id`` as raw parameters of the search space (:mod:`sb3_vbppe.zoo.samplers`)."""
    from sb3_vbppe.vbppe import GaussianProcess, PooledNoise, Replicates, RewardModel, SampleMean
    from sb3_vbppe.vbppe.vbppe import DEPRECATED_ARGUMENTS, reward_model_argument
    from sb3_vbppe.zoo import load_entry
    from sb3_vbppe.zoo.samplers import NET_ARCHS

    entry = load_entry(algo, env_id)
    kwargs = entry.get("policy_kwargs", {})
    net_arch = [] if entry["policy"] == "LinearPolicy" else list(kwargs.get("net_arch", [40, 40]))
    names = [name for name, layers in NET_ARCHS.items() if layers == net_arch]
    if not names:
        raise ValueError(f"the {env_id} entry's network {net_arch} is not in the search space {NET_ARCHS}")
    keys = ["population_size", "n_eval_episodes", "kl_bound", "ess_fraction", "init_std"]
    params: dict[str, Any] = {key: entry[key] for key in keys}
    params["net_arch"] = names[0]
    params["normalize_observations"] = bool(entry.get("normalize_observations", False))
    params["mirrored_sampling"] = bool(entry.get("mirrored_sampling", False))
    params |= _step_control_params(entry.get("step_control"))
    if algo == "ephe_rw":
        params["min_std"] = entry["min_std"]
        return params
    model = reward_model_argument(entry.get("reward_model"), {k: entry[k] for k in DEPRECATED_ARGUMENTS if k in entry})
    model_names: dict[type[RewardModel], str] = {
        Replicates: "replicates",
        SampleMean: "sample_mean",
        PooledNoise: "pooled_noise",
        GaussianProcess: "gaussian_process",
    }
    if type(model) not in model_names:
        choices = sorted(model_names.values())
        raise ValueError(f"the {env_id} entry's reward model {model!r} is not in the search space {choices}")
    params["reward_model"] = model_names[type(model)]
    if not isinstance(model, Replicates):  # the other models' K has a parameter of its own (another range)
        params["any_eval_episodes"] = params.pop("n_eval_episodes")
    if isinstance(model, GaussianProcess):
        params["reward_history"] = model.history
    if isinstance(model, PooledNoise):
        params |= {"noise_scale": model.scale, "noise_pool": model.pool}
        if model.probes:
            params["noise_probes"] = model.probes
    return params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=["vbppe", "ephe_rw"], default="vbppe")
    parser.add_argument("--env", required=True)
    parser.add_argument("--trials", type=int, default=20, help="total trials wanted in the study")
    parser.add_argument("--steps", type=int, default=1_000_000, help="env steps per seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103])
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--startup-trials", type=int, default=5)
    parser.add_argument("--storage", required=True, help="an Optuna storage URL, e.g. sqlite:///study.db")
    parser.add_argument("--study", required=True)
    parser.add_argument("--sampler-seed", type=int, default=100)
    parser.add_argument("--score", choices=SCORES, default="within-budget", help="see benchmarks.tune.SCORES")
    parser.add_argument(
        "--enqueue",
        action="append",
        default=[],
        metavar="JSON",
        help="add a trial with these raw parameters of the search space first (repeatable; may be pruned)",
    )
    parser.add_argument("--enqueue-entry", action="store_true", help="add the packaged entry as a trial (not pruned)")
    args = parser.parse_args()

    import optuna

    from sb3_vbppe.zoo.samplers import SAMPLERS

    study = optuna.create_study(
        study_name=args.study,
        storage=args.storage,
        load_if_exists=True,
        direction="maximize",
        sampler=optuna.samplers.TPESampler(n_startup_trials=args.startup_trials, seed=args.sampler_seed),
        pruner=optuna.pruners.MedianPruner(n_startup_trials=args.startup_trials, n_warmup_steps=0),
    )
    from sb3_vbppe.zoo import load_entry

    n_envs = int(load_entry(args.algo, args.env).get("n_envs", 1))

    def objective(trial: optuna.Trial) -> float:
        params = SAMPLERS[args.algo](trial, 0, n_envs, {})
        scores = []
        for step, seed in enumerate(args.seeds):
            start = time.time()
            scores.append(train_and_score(args.algo, args.env, params, seed, args.steps, args.eval_episodes, args.score))
            print(f"trial {trial.number} seed {seed}: {scores[-1]:.1f} ({time.time() - start:.0f} s)", flush=True)
            trial.report(float(np.mean(scores)), step)
            is_entry = trial.user_attrs.get("entry", False)
            if step < len(args.seeds) - 1 and not is_entry and trial.should_prune():
                raise optuna.TrialPruned()
        trial.set_user_attr("scores", scores)
        return float(np.mean(scores))

    if args.enqueue_entry:
        study.enqueue_trial(entry_params(args.algo, args.env), user_attrs={"entry": True}, skip_if_exists=True)
    for params in args.enqueue:
        study.enqueue_trial(json.loads(params), user_attrs={"enqueued": True}, skip_if_exists=True)
    done = sum(t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED) for t in study.trials)
    if done < args.trials:
        study.optimize(objective, n_trials=args.trials - done)
    frame = study.trials_dataframe()
    # The reports after each seed (what the pruner saw), which the table would leave out: step -> running mean
    frame["intermediate_values"] = [json.dumps(trial.intermediate_values) for trial in study.trials]
    path = Path(args.storage.removeprefix("sqlite:///")).with_name(f"{args.study}_trials.csv")
    frame.to_csv(path, index=False)
    best = study.best_trial
    print(f"best: trial {best.number}, {best.value:.1f} ({best.user_attrs.get('scores')}), {best.params}")
    print(f"trials written to {path}")


if __name__ == "__main__":
    main()
