"""
rl-baselines3-zoo integration (``python -m sb3_vbppe.zoo``), end to end on tiny budgets: train, the zoo's log layout,
enjoy, the plots, the shipped hyperparameter files found without ``-conf``, and the hyperparameter search.
"""

import pytest

# The `zoo` extra (CI installs it); checked before anything that comes with it (yaml, optuna) is imported.
pytest.importorskip("rl_zoo3", reason='rl_zoo3 is not installed (pip install -e ".[zoo]")')

import importlib
import importlib.resources
import importlib.util
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import optuna
import yaml
from stable_baselines3.common.env_util import make_vec_env
from torch import nn

from sb3_vbppe.common.step_control import ClipUpStep, CumulativeStepSize
from sb3_vbppe.experimental import ExperimentalGaussianProcess
from sb3_vbppe.vbppe import GaussianProcess, PooledNoise, Replicates, SampleMean
from sb3_vbppe.zoo import ZOO_ALGOS, hyperparams_file, load_entry, packaged_config_algo, register
from sb3_vbppe.zoo.callbacks import IterationTrialEvalCallback
from sb3_vbppe.zoo.samplers import (
    ACTIVATION_FN,
    CONVERTERS,
    MAX_EVAL_EPISODES,
    NET_ARCHS,
    POPULATION_SIZE_RANGE,
    REWARD_MODEL_NAMES,
    SAMPLERS,
    STEP_CONTROL_NAMES,
    VBPPE_MIN_EVAL_EPISODES,
)

ROOT = Path(__file__).resolve().parents[1]
MUJOCO_ENTRIES = {
    "InvertedPendulum-v5",
    "InvertedDoublePendulum-v5",
    "Swimmer-v5",
    "Hopper-v5",
    "HalfCheetah-v5",
    "Walker2d-v5",
}
#: The entries that need the `box2d` extra
BOX2D_ENTRIES = {"LunarLander-v3", "LunarLanderContinuous-v3", "BipedalWalker-v3"}
ALGOS = ["vbppe", "ephe_rw"]
TINY = {
    "Pendulum-v1": {
        "n_envs": 4,
        "n_timesteps": 6400,
        "policy": "MlpPolicy",
        "population_size": 4,
        "n_eval_episodes": 4,
        "ensemble_size": 3,
        "policy_kwargs": "dict(net_arch=[8], activation_fn=nn.Tanh)",
    }
}


def run(module: str, *args: str, cwd: Path) -> str:
    """Run ``python -m module args`` on the checkout's package, headless; return its stdout (fail on an error)."""
    result = subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        env={
            "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]),
            "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
            "MPLBACKEND": "Agg",
        },
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


def zoo(*args: str, cwd: Path) -> str:
    return run("sb3_vbppe.zoo", *args, cwd=cwd)


def load_config(path: Path) -> dict:
    """A run's ``config.yml`` (an OrderedDict dump) as a dict."""
    text = path.read_text().replace("!!python/object/apply:collections.OrderedDict", "")
    return dict(yaml.safe_load(text)[0])


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """Both algorithms trained on a tiny budget into one log folder, with evaluations and TensorBoard."""
    tmp = tmp_path_factory.mktemp("zoo")
    conf = tmp / "tiny.yml"
    conf.write_text(yaml.safe_dump(TINY))
    for algo in ALGOS:
        args = ["--algo", algo, "--env", "Pendulum-v1", "-conf", str(conf), "--seed", "0", "-f", str(tmp / "logs")]
        zoo(*args, "--eval-freq", "400", "--eval-episodes", "2", "-tb", str(tmp / "tb" / algo), cwd=tmp)
    return tmp


@pytest.mark.parametrize("algo", ALGOS)
def test_zoo_train_layout(algo, trained):
    run_dir = trained / "logs" / algo / "Pendulum-v1_1"
    assert (run_dir / "Pendulum-v1.zip").exists() and (run_dir / "best_model.zip").exists()
    assert sorted(p.name for p in run_dir.glob("*.monitor.csv")) == [f"{i}.monitor.csv" for i in range(4)]
    assert load_config(run_dir / "Pendulum-v1" / "config.yml")["population_size"] == 4
    evaluations = np.load(run_dir / "evaluations.npz")
    assert list(evaluations["timesteps"]) == list(range(400, 6401, 400))  # the zoo counts eval_freq in transitions
    assert any((trained / "tb" / algo).rglob("events.out.tfevents*"))


@pytest.mark.parametrize("algo", ALGOS)
def test_zoo_enjoy(algo, trained):
    out = zoo(
        "enjoy", "--algo", algo, "--env", "Pendulum-v1", "-f", str(trained / "logs"), "--no-render", "-n", "400", cwd=trained
    )
    # 400 steps of the trained model: two whole Pendulum episodes, with (negative) Pendulum returns
    episodes = [float(value) for value in re.findall(r"^Episode Reward: (-?[\d.]+)$", out, flags=re.MULTILINE)]
    mean = re.search(r"^Mean reward: (-?[\d.]+) \+/- ", out, flags=re.MULTILINE)
    assert len(episodes) == 2 and mean is not None and "Mean episode length: 200.00 +/- 0.00" in out
    assert all(value < 0 for value in episodes) and float(mean.group(1)) == pytest.approx(np.mean(episodes), abs=0.01)


def test_zoo_plots(trained):
    """rl_zoo3's plot scripts read the runs: training curves from the monitor files, the evaluations' table."""
    try:
        importlib.import_module("rl_zoo3.plots")
    except Exception as error:  # rliable's arch fails on import with pandas >= 3, which rl_zoo3[plots] excludes
        pytest.skip(f"rl_zoo3.plots does not import here ({type(error).__name__}: {error}); reinstall the zoo extra")
    logs = str(trained / "logs")
    run("rl_zoo3.cli", "plot_train", "-a", "vbppe", "-e", "Pendulum-v1", "-f", logs, "-w", "4", cwd=trained)
    out = run(
        "rl_zoo3.cli", "all_plots", "-a", *ALGOS, "-e", "Pendulum-v1", "-f", logs, "--no-display", "-o", "res", cwd=trained
    )
    assert "|Pendulum-v1 |" in out and "VBPPE" in out and "EPHE_RW" in out
    assert (trained / "res.pkl").exists()


def test_packaged_config_is_chosen_without_conf():
    assert packaged_config_algo(["--algo", "vbppe", "--env", "Pendulum-v1"]) == "vbppe"
    assert packaged_config_algo(["--env", "Pendulum-v1", "--algo=ephe_rw", "-params", "n_envs:4"]) == "ephe_rw"
    assert packaged_config_algo(["--alg", "vbppe"]) == "vbppe"  # argparse's prefixes, as in rl_zoo3's parser
    for given in (["-conf", "mine.yml"], ["--conf-file", "mine.yml"], ["--conf-file=mine.yml"]):
        assert packaged_config_algo(["--algo", "vbppe", *given]) is None
    assert packaged_config_algo(["--algo", "ppo"]) is None
    assert packaged_config_algo([]) is None  # rl_zoo3's default algorithm, ppo
    assert packaged_config_algo(["--algo"]) is None  # left to rl_zoo3's parser to reject
    for algo in ALGOS:
        assert hyperparams_file(algo).is_file()
    with pytest.raises(KeyError):
        hyperparams_file("ppo")


def test_train_reads_packaged_hyperparameters(tmp_path):
    """``--algo vbppe --env Pendulum-v1`` without ``-conf`` trains the shipped paper entry (shrunk by ``-params``)."""
    args = ["--algo", "vbppe", "--env", "Pendulum-v1", "-n", "3000", "--seed", "0", "--eval-freq", "-1"]
    out = zoo(*args, "-params", "population_size:4", "n_eval_episodes:4", "n_envs:4", "-f", str(tmp_path), cwd=tmp_path)
    with importlib.resources.as_file(hyperparams_file("vbppe")) as path:
        assert f"Loading hyperparameters from: {path}" in out
    config = load_config(tmp_path / "vbppe" / "Pendulum-v1_1" / "Pendulum-v1" / "config.yml")
    assert config["eq6_scale"] == "results" and config["policy_kwargs"] == "dict(net_arch=[40, 40], activation_fn=nn.Tanh)"
    assert config["population_size"] == 4 and config["n_envs"] == 4


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="needs the `mujoco` extra")
@pytest.mark.parametrize("algo", ALGOS)
def test_mujoco_entry_trains_through_the_zoo(algo, tmp_path):
    """The benchmark's entries (LinearPolicy, observation normalisation) run through ``python -m sb3_vbppe.zoo``."""
    args = ["--algo", algo, "--env", "Hopper-v5", "-n", "2000", "--seed", "0", "--eval-freq", "-1", "-f", str(tmp_path)]
    zoo(*args, cwd=tmp_path)  # the entry's own 16 envs (VBPPE's, with common random numbers, must be J * K)
    config = load_config(tmp_path / algo / "Hopper-v5_1" / "Hopper-v5" / "config.yml")
    assert config["policy"] == "LinearPolicy" and config["normalize_observations"] is True
    if algo == "vbppe":  # 0.4.0's entry: the evaluated ARS-like setting with its step control
        assert config["step_control"] == "ClipUpStep(max_speed=0.02, scale_rate=0.0)" and config["mirrored_sampling"]
    model = ZOO_ALGOS[algo].load(tmp_path / algo / "Hopper-v5_1" / "Hopper-v5.zip")
    assert float(model.policy.obs_normalizer.count) > 0


@pytest.mark.parametrize("algo", ALGOS)
def test_zoo_optimize(algo, tmp_path):
    """Two trials of the search run to the end (each trial is one whole iteration here) and are reported."""
    args = ["--algo", algo, "--env", "Pendulum-v1", "-params", "n_envs:16", "-optimize", "--n-trials", "2"]
    args += ["--n-timesteps", "2000", "--sampler", "random", "--seed", "1", "--eval-episodes", "2", "--no-optim-plots"]
    out = zoo(*args, "-f", str(tmp_path), cwd=tmp_path)
    assert "Number of finished trials:  2" in out
    (report,) = (tmp_path / algo).glob("report_Pendulum-v1_2-trials-2000-random-median_*.csv")
    text = report.read_text()
    assert text.count("COMPLETE") == 2 and "params_population_size" in text


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("n_envs", [1, 16, 100])
def test_samplers_give_valid_constructor_kwargs(algo, n_envs):
    """Every sampled point builds a model that runs ``n_envs`` envs; a stored trial converts to the same kwargs."""
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=n_envs))
    env = make_vec_env("Pendulum-v1", n_envs=2)
    for _ in range(4):
        trial = study.ask()
        kwargs = SAMPLERS[algo](trial, 1, n_envs, {})
        assert kwargs["population_size"] * kwargs["n_eval_episodes"] >= n_envs
        assert CONVERTERS[algo](trial.params) == kwargs
        model = ZOO_ALGOS[algo](env=env, **kwargs)
        assert model.policy_kwargs["activation_fn"] is ACTIVATION_FN
        study.tell(trial, 0.0)
    base = {"population_size", "kl_bound", "ess_fraction", "init_std", "net_arch", "normalize_observations"}
    base |= {"mirrored_sampling", "step_control"}
    for trial in study.trials:
        step = trial.params["step_control"]
        assert step in STEP_CONTROL_NAMES
        common = base | {"csa": {"csa_damping", "csa_scale_rate"}, "clipup": {"clipup_max_speed", "clipup_hold_width"}}.get(
            step, set()
        )
        if algo == "ephe_rw":
            assert set(trial.params) == common | {"n_eval_episodes", "min_std"}
        elif trial.params["reward_model"] == "replicates":
            assert set(trial.params) == common | {"reward_model", "n_eval_episodes"}
        else:
            assert trial.params["reward_model"] in REWARD_MODEL_NAMES
            any_k = {"reward_model", "any_eval_episodes"}
            if trial.params["reward_model"] == "gaussian_process":
                any_k |= {"reward_history"}
            if trial.params["reward_model"] == "pooled_noise":
                any_k |= {"noise_scale", "noise_pool"}
                if trial.params["any_eval_episodes"] == 1:
                    any_k |= {"noise_probes"}
            assert set(trial.params) == common | any_k


@pytest.mark.parametrize("algo", ALGOS)
def test_samplers_corners_construct(algo):
    """The corners of the search space (smallest and largest of every range, every network) are valid."""
    from sb3_vbppe.zoo import samplers

    env = make_vec_env("Pendulum-v1", n_envs=2)
    min_episodes = VBPPE_MIN_EVAL_EPISODES if algo == "vbppe" else samplers.EPHE_RW_MIN_EVAL_EPISODES
    assert VBPPE_MIN_EVAL_EPISODES == 4  # alpha0 + K/2 > 1 with the paper's alpha0 = -1/2
    corners = [
        (POPULATION_SIZE_RANGE[0], min_episodes, 0, "small"),
        (POPULATION_SIZE_RANGE[1], MAX_EVAL_EPISODES, 1, "paper"),
        (POPULATION_SIZE_RANGE[0], MAX_EVAL_EPISODES, 0, "medium"),
        (POPULATION_SIZE_RANGE[1], min_episodes, 1, "linear"),
    ]
    assert set(NET_ARCHS) == {net_arch for *_, net_arch in corners}
    for population_size, n_eval_episodes, end, net_arch in corners:
        params = {
            "population_size": population_size,
            "n_eval_episodes": n_eval_episodes,
            "kl_bound": samplers.KL_BOUND_RANGE[end],
            "ess_fraction": samplers.ESS_FRACTION_RANGE[end],
            "init_std": samplers.INIT_STD_RANGE[end],
            "net_arch": net_arch,
            "normalize_observations": bool(end),
            "mirrored_sampling": bool(end),
            # the step controls at both ends of their ranges: CSA's damping at the low corner, ClipUp's speed at the high
            "step_control": "clipup" if end else "csa",
            "csa_damping": samplers.CSA_DAMPING_RANGE[0],
            "csa_scale_rate": samplers.CSA_SCALE_RATE_RANGE[0],
            "clipup_max_speed": samplers.CLIPUP_MAX_SPEED_RANGE[1],
            "clipup_hold_width": True,
        }
        if algo == "ephe_rw":
            params["min_std"] = samplers.MIN_STD_RANGE[end]
        else:
            params["reward_model"] = "replicates"
        kwargs = SAMPLERS[algo](optuna.trial.FixedTrial(params), 1, 16, {})
        assert kwargs["mirrored_sampling"] is bool(end) and (kwargs["population_size"] % 2 == 0 or not end)
        assert kwargs["policy_kwargs"]["net_arch"] == NET_ARCHS[net_arch]
        assert kwargs["policy"] == ("LinearPolicy" if net_arch == "linear" else "MlpPolicy")
        expected_step = (
            ClipUpStep(max_speed=10.0, scale_rate=0.0) if end else CumulativeStepSize(damping_factor=0.5, scale_rate=0.01)
        )
        assert kwargs["step_control"] == expected_step
        assert not {"csa_damping", "csa_scale_rate", "clipup_max_speed", "clipup_hold_width"} & set(kwargs)
        model = ZOO_ALGOS[algo](env=env, **kwargs)
        assert (model.policy.obs_normalizer is not None) == bool(end) and model.step_control == expected_step


def test_vbppe_sampler_reward_model_corners_construct():
    """The other reward models' corners: one episode per candidate or the most, no history or the longest, mirrored."""
    from sb3_vbppe.zoo import samplers

    env = make_vec_env("Pendulum-v1", n_envs=2)
    assert REWARD_MODEL_NAMES == ("replicates", "sample_mean", "pooled_noise", "gaussian_process")
    for end, name in [(end, name) for name in REWARD_MODEL_NAMES[1:] for end in (0, 1)]:
        params = {
            "reward_model": name,
            "population_size": samplers.POPULATION_SIZE_RANGE[end] + 1,
            "kl_bound": samplers.KL_BOUND_RANGE[end],
            "ess_fraction": samplers.ESS_FRACTION_RANGE[end],
            "init_std": samplers.INIT_STD_RANGE[end],
            "net_arch": "small",
            "normalize_observations": False,
            "mirrored_sampling": True,
            "any_eval_episodes": 1 if end == 0 else MAX_EVAL_EPISODES,
            "step_control": "none",
        }
        expected = SampleMean()
        if name == "gaussian_process":
            params["reward_history"] = samplers.REWARD_HISTORY_RANGE[end]
            expected = GaussianProcess(history=params["reward_history"])
        if name == "pooled_noise":
            params |= dict(noise_scale=samplers.NOISE_SCALE_RANGE[end], noise_pool=samplers.NOISE_POOL_RANGE[end])
            if end == 0:  # K = 1: the most probes
                params["noise_probes"] = max(samplers.NOISE_PROBES)
            expected = PooledNoise(
                probes=params.get("noise_probes", 0), pool=params["noise_pool"], scale=params["noise_scale"]
            )
        kwargs = SAMPLERS["vbppe"](optuna.trial.FixedTrial(params), 1, 16, {})
        assert kwargs["reward_model"] == expected and kwargs["population_size"] % 2 == 0
        assert not {"reward_history", "noise_scale", "noise_pool", "noise_probes", "any_eval_episodes"} & set(kwargs)
        model = ZOO_ALGOS["vbppe"](env=env, **kwargs)
        assert model.reward_model == expected and model.n_eval_episodes == params["any_eval_episodes"]


def test_a_trial_stored_by_020_converts_to_its_reward_model():
    """0.2.0's trial parameters (``regression_kernel``, ``regression_eval_episodes``) give the same model, unwarned."""
    from sb3_vbppe.zoo import samplers

    common = dict(population_size=16, kl_bound=0.5, ess_fraction=0.5, init_std=1.0, net_arch="small")
    common |= dict(normalize_observations=False, mirrored_sampling=False)  # 0.2.0 had no step_control: none
    noise = dict(noise_probes=4, noise_pool=10, noise_scale=0.03)
    stored = [
        (dict(reward_model="replicates", n_eval_episodes=8), Replicates(), 8),
        (dict(regression_kernel="rbf", reward_history=2), GaussianProcess(history=2), 1),
        (dict(regression_kernel="linear", reward_history=0), ExperimentalGaussianProcess(history=0, kernel="linear"), 1),
        (dict(regression_kernel="none", reward_history=3), SampleMean(), 1),
        (dict(regression_kernel="independent", reward_history=1, **noise), PooledNoise(probes=4, pool=10, scale=0.03), 1),
        (dict(regression_kernel="independent", reward_history=1, regression_eval_episodes=2), PooledNoise(), 2),
    ]
    for raw, expected, n_eval_episodes in stored:
        if "regression_kernel" in raw:
            raw = dict(reward_model="regression", regression_eval_episodes=1) | raw
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)
            kwargs = samplers.convert_params(common | raw)
        assert type(kwargs["reward_model"]) is type(expected) and kwargs["reward_model"] == expected
        assert kwargs["n_eval_episodes"] == n_eval_episodes
        assert not {"regression_kernel", "regression_eval_episodes", "reward_history", *noise} & set(kwargs)


class AlwaysPrune(optuna.pruners.BasePruner):
    def prune(self, study, trial):
        return True


def tiny_model(algo: str):
    env = make_vec_env("Pendulum-v1", n_envs=4)  # an iteration: 16 episodes of 200 steps = 800 VecEnv steps
    return ZOO_ALGOS[algo]("MlpPolicy", env, population_size=4, n_eval_episodes=4, policy_kwargs=dict(net_arch=[4]), seed=0)


@pytest.mark.parametrize("algo", ALGOS)
def test_trial_eval_callback_evaluates_each_model_once(algo, tmp_path):
    """Reports at every one of the zoo's points (16 here), fresh evaluations only for new models, and the final one."""
    model = tiny_model(algo)
    study = optuna.create_study(direction="maximize", pruner=optuna.pruners.NopPruner())
    trial = study.ask()
    callback = IterationTrialEvalCallback(
        make_vec_env("Pendulum-v1", n_envs=1), trial, n_eval_episodes=1, eval_freq=100, log_path=str(tmp_path)
    )
    model.learn(6400, callback=callback)
    assert model.n_iterations == 2
    evaluated = np.load(tmp_path / "evaluations.npz")["timesteps"]
    # model 0 at the first point, model 1 at the first point after iteration 1, model 2 when training ends
    assert list(evaluated) == [400, 3600, 6400]
    assert sorted(study.trials[0].intermediate_values) == list(range(1, 17))
    assert callback.last_mean_reward == pytest.approx(float(np.load(tmp_path / "evaluations.npz")["results"][-1].mean()))


@pytest.mark.parametrize("algo", ALGOS)
def test_trial_eval_callback_prunes_cleanly(algo, tmp_path):
    """A pruned trial stops inside the iteration, with the model as before it, and is not evaluated again at the end."""
    model = tiny_model(algo)
    trial = optuna.create_study(pruner=AlwaysPrune()).ask()
    callback = IterationTrialEvalCallback(
        make_vec_env("Pendulum-v1", n_envs=1), trial, n_eval_episodes=1, eval_freq=100, log_path=str(tmp_path)
    )
    model.learn(6400, callback=callback)
    assert callback.is_pruned and model.n_iterations == 0 and model.num_timesteps == 400
    assert list(np.load(tmp_path / "evaluations.npz")["timesteps"]) == [400]


def test_register_replaces_only_the_trial_callback():
    register()
    register()  # idempotent
    from rl_zoo3 import exp_manager, hyperparams_opt
    from rl_zoo3.utils import ALGOS as zoo_algos

    assert exp_manager.TrialEvalCallback is IterationTrialEvalCallback
    for algo in ALGOS:
        assert zoo_algos[algo] is ZOO_ALGOS[algo]
        assert hyperparams_opt.HYPERPARAMS_SAMPLER[algo] is SAMPLERS[algo]
    assert "ppo" in zoo_algos and "ppo" in hyperparams_opt.HYPERPARAMS_SAMPLER


def test_benchmarks_zoo_is_an_alias():
    import benchmarks.zoo
    import sb3_vbppe.zoo

    assert benchmarks.zoo.main is sb3_vbppe.zoo.main and benchmarks.zoo.ZOO_ALGOS is sb3_vbppe.zoo.ZOO_ALGOS


def test_shipped_hyperparameters_construct():
    """Every entry of the shipped zoo files (package data) builds a model, the paper's settings included."""
    for algo in ALGOS:
        entries = yaml.safe_load(hyperparams_file(algo).read_text())
        assert entries == yaml.safe_load(
            (importlib.resources.files("sb3_vbppe") / "zoo" / "hyperparams" / f"{algo}.yml").read_text()
        )
        assert "Pendulum-v1" in entries
        for env_id in entries:
            if env_id in MUJOCO_ENTRIES and importlib.util.find_spec("mujoco") is None:
                continue  # the `mujoco` extra is not installed
            if env_id in BOX2D_ENTRIES and importlib.util.find_spec("Box2D") is None:
                continue  # the `box2d` extra is not installed
            params = load_entry(algo, env_id)
            n_envs = params.pop("n_envs")
            params.pop("n_timesteps")
            envs = n_envs if params.get("common_random_numbers") else min(n_envs, 2)  # CRN in process: J * K envs
            model = ZOO_ALGOS[algo](params.pop("policy"), make_vec_env(env_id, n_envs=envs), **params)
            assert model.population_size * model.n_eval_episodes >= n_envs


def test_load_entry_reads_the_shipped_file():
    """load_entry: the yml entry as written, policy_kwargs evaluated as rl_zoo3 does, a fresh dict each call."""
    path = ROOT / "sb3_vbppe" / "zoo" / "hyperparams" / "vbppe.yml"
    raw = yaml.safe_load(path.read_text())["Pendulum-v1"]
    entry = load_entry("vbppe", "Pendulum-v1")
    assert raw["policy_kwargs"] == "dict(net_arch=[40, 40], activation_fn=nn.Tanh)"
    assert entry["policy_kwargs"] == dict(net_arch=[40, 40], activation_fn=nn.Tanh)
    assert {k: v for k, v in entry.items() if k != "policy_kwargs"} == {k: v for k, v in raw.items() if k != "policy_kwargs"}
    assert entry["n_envs"] == 676 and entry["population_size"] == 26 and entry["n_timesteps"] == 1.352e8
    assert load_entry("VBPPE", "Pendulum-v1") == entry  # the algorithm's name in any case
    entry["population_size"] = 1
    assert load_entry("vbppe", "Pendulum-v1")["population_size"] == 26
    # An entry without policy_kwargs (the linear policy) comes back as written
    raw = yaml.safe_load((ROOT / "sb3_vbppe" / "zoo" / "hyperparams" / "ephe_rw.yml").read_text())["Swimmer-v5"]
    assert "policy_kwargs" not in raw and load_entry("ephe_rw", "Swimmer-v5") == raw


def test_load_entry_errors():
    with pytest.raises(ValueError, match=r"algo must be one of \['ephe_rw', 'vbppe'\], got 'ppo'"):
        load_entry("ppo", "Pendulum-v1")
    with pytest.raises(ValueError, match=r"env_id 'Taxi-v3' has no entry in vbppe.yml; the entries are \[.*'Pendulum-v1'"):
        load_entry("vbppe", "Taxi-v3")


# --- record_video, push_to_hub, load_from_hub -------------------------------------------------------------------------

REPO_ID = "someone/vbppe-Pendulum-v1"  # rl_zoo3's default repository name: <organization>/<algo>-<env>
#: What rl_zoo3's push_to_hub puts in the repository (the video, replay.mp4, only when rendering) and load_from_hub reads
HUB_FILES = {"vbppe-Pendulum-v1.zip", "config.yml", "args.yml", "env_kwargs.yml", "train_eval_metrics.zip"}


def test_zoo_record_video(trained, tmp_path):
    """``record_video`` of a zoo-trained VBPPE: SB3's VecVideoRecorder (moviepy) of Pendulum's rgb frames (pygame)."""
    for module in ("moviepy", "pygame"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"record_video needs {module} (the `tests` extra)")
    out = zoo(
        "record_video",
        *("--algo", "vbppe", "--env", "Pendulum-v1", "-f", str(trained / "logs"), "-n", "50"),
        *("--output-folder", str(tmp_path / "videos")),
        cwd=tmp_path,
    )
    (video,) = (tmp_path / "videos").glob("*.mp4")
    assert video.name == "final-model-vbppe-Pendulum-v1-step-0-to-step-50.mp4" and video.stat().st_size > 0
    assert "Loading" in out and str(trained / "logs" / "vbppe" / "Pendulum-v1_1" / "Pendulum-v1.zip") in out


@pytest.fixture(scope="module")
def pushed(trained, tmp_path_factory):
    """
    ``push_to_hub`` of the zoo-trained VBPPE up to the network: huggingface_hub's ``HfApi.create_repo``,
    ``snapshot_download`` and ``upload_folder`` (the calls of rl_zoo3's ``package_to_hub`` that reach the Hub) are
    replaced by recorders. The network calls themselves are not tested here (the Hub cannot be reached from the tests).
    Returns the recorded calls and the local repository folder that would have been uploaded.
    """
    from huggingface_hub import HfApi

    from sb3_vbppe.zoo import main

    tmp = tmp_path_factory.mktemp("hub")
    calls: dict = {}

    def create_repo(self, repo_id, **kwargs):
        calls["create_repo"] = dict(repo_id=repo_id, **kwargs)
        return f"https://huggingface.co/{repo_id}"

    def snapshot_download(self, repo_id, local_dir, **kwargs):
        calls["snapshot_download"] = dict(repo_id=repo_id, local_dir=Path(local_dir))
        Path(local_dir).mkdir(parents=True, exist_ok=True)  # a new, empty repository
        return str(local_dir)

    def upload_folder(self, repo_id, folder_path, **kwargs):
        files = sorted(path.name for path in Path(folder_path).iterdir())
        calls["upload_folder"] = dict(repo_id=repo_id, folder_path=Path(folder_path), files=files, **kwargs)

    hf_push = importlib.import_module("huggingface_sb3.push_to_hub")
    had_generate_metadata = hasattr(hf_push, "generate_metadata")
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(tmp)  # rl_zoo3 builds the repository in ./hub/<name>
        patch.setattr(HfApi, "create_repo", create_repo)
        patch.setattr(HfApi, "snapshot_download", snapshot_download)
        patch.setattr(HfApi, "upload_folder", upload_folder)
        args = ["--algo", "vbppe", "--env", "Pendulum-v1", "-f", str(trained / "logs"), "-orga", "someone"]
        main(["push_to_hub", *args, "-m", "VBPPE on Pendulum", "--no-render"])  # --no-render: no replay video
    # The compatibility shim (rl_zoo3 2.9 imports a name that sb3-team-hf-integration 3.2 renamed) is undone
    assert hasattr(hf_push, "generate_metadata") == had_generate_metadata
    return calls, tmp / "hub" / "vbppe-Pendulum-v1"


def test_zoo_push_to_hub(pushed, trained):
    """
    ``push_to_hub`` creates ``someone/vbppe-Pendulum-v1`` and uploads the packaged model (the zip, its unzipped
    members, the run's config files, the evaluation, the model card). Up to the network call only: the Hub itself is
    replaced by recorders (:func:`pushed`).
    """
    calls, repo = pushed
    assert calls["create_repo"]["repo_id"] == REPO_ID and calls["snapshot_download"]["repo_id"] == REPO_ID
    upload = calls["upload_folder"]
    assert upload["repo_id"] == REPO_ID and upload["commit_message"] == "VBPPE on Pendulum"
    assert upload["folder_path"] == Path("hub") / "vbppe-Pendulum-v1"
    assert HUB_FILES | {"README.md", "results.json", "vbppe-Pendulum-v1"} <= set(upload["files"])
    run_dir = trained / "logs" / "vbppe" / "Pendulum-v1_1"
    assert (repo / "config.yml").read_text() == (run_dir / "Pendulum-v1" / "config.yml").read_text()
    assert "# **VBPPE** Agent playing **Pendulum-v1**" in (repo / "README.md").read_text()
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    uploaded = ZOO_ALGOS["vbppe"].load(repo / "vbppe-Pendulum-v1.zip")
    original = ZOO_ALGOS["vbppe"].load(run_dir / "Pendulum-v1.zip")
    np.testing.assert_array_equal(uploaded.predict(obs)[0], original.predict(obs)[0])


def test_zoo_load_from_hub(pushed, tmp_path, monkeypatch):
    """
    ``load_from_hub`` downloads the pushed repository's files into the zoo's layout, which ``enjoy`` and ``load`` read.
    Up to the network call only: huggingface_hub's ``hf_hub_download`` (what ``huggingface_sb3.load_from_hub`` calls)
    serves the files of the repository that :func:`pushed` built, and answers a missing file as the Hub does (404).
    """
    from unittest import mock

    import huggingface_hub
    import huggingface_sb3
    from huggingface_hub import errors

    from sb3_vbppe.zoo import main

    _, repo = pushed
    downloads = []

    def hf_hub_download(repo_id, filename, **kwargs):
        downloads.append((repo_id, filename))
        if not (repo / filename).is_file():
            error = getattr(errors, "RemoteEntryNotFoundError", errors.EntryNotFoundError)
            raise error(f"404 Client Error: Entry Not Found for {repo_id}/{filename}", response=mock.MagicMock())
        return str(repo / filename)

    monkeypatch.setattr(huggingface_hub, "hf_hub_download", hf_hub_download)
    monkeypatch.setenv("TRUST_REMOTE_CODE", "True")  # huggingface_sb3 refuses to fetch pickled files without it
    download = huggingface_sb3.load_from_hub
    main(["load_from_hub", "--algo", "vbppe", "--env", "Pendulum-v1", "-f", str(tmp_path / "logs"), "-orga", "someone"])
    assert huggingface_sb3.load_from_hub is download  # the compatibility wrapper is undone
    assert {repo_id for repo_id, _ in downloads} == {REPO_ID}
    assert {filename for _, filename in downloads} == HUB_FILES | {"vec_normalize.pkl"}  # the last one is missing
    run_dir = tmp_path / "logs" / "vbppe" / "Pendulum-v1_1"
    assert (run_dir / "Pendulum-v1.zip").read_bytes() == (repo / "vbppe-Pendulum-v1.zip").read_bytes()
    assert {path.name for path in (run_dir / "Pendulum-v1").iterdir()} == {"config.yml", "args.yml", "env_kwargs.yml"}
    assert sorted(p.name for p in run_dir.glob("*.monitor.csv")) == [f"{i}.monitor.csv" for i in range(4)]
    logs = str(tmp_path / "logs")
    out = zoo("enjoy", "--algo", "vbppe", "--env", "Pendulum-v1", "-f", logs, "--no-render", "-n", "200", cwd=tmp_path)
    assert "Mean episode length: 200.00 +/- 0.00" in out
