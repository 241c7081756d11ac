"""rl-baselines3-zoo integration, end to end on a tiny budget: train, the zoo's log layout, enjoy."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("rl_zoo3")  # the `zoo` extra; CI installs it

ROOT = Path(__file__).resolve().parents[1]
MUJOCO_ENTRIES = {"InvertedPendulum-v5", "Swimmer-v5"}


def zoo(*args: str, cwd: Path) -> str:
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks.zoo", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


@pytest.mark.parametrize("algo", ["vbppe", "ephe_rw"])
def test_zoo_train_and_enjoy(algo, tmp_path):
    config = {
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
    conf = tmp_path / "tiny.yml"
    conf.write_text(yaml.safe_dump(config))
    logs = tmp_path / "logs"
    args = ["--algo", algo, "--env", "Pendulum-v1", "-conf", str(conf), "--seed", "0", "-f", str(logs)]
    zoo(*args, "--eval-freq", "400", "--eval-episodes", "2", "-tb", str(tmp_path / "tb"), cwd=tmp_path)

    run = logs / algo / "Pendulum-v1_1"
    assert (run / "Pendulum-v1.zip").exists() and (run / "best_model.zip").exists()
    assert sorted(p.name for p in run.glob("*.monitor.csv")) == [f"{i}.monitor.csv" for i in range(4)]
    saved = yaml.safe_load(
        (run / "Pendulum-v1" / "config.yml").read_text().replace("!!python/object/apply:collections.OrderedDict", "")
    )
    assert saved is not None
    evaluations = np.load(run / "evaluations.npz")
    assert list(evaluations["timesteps"]) == list(range(400, 6401, 400))  # the zoo counts eval_freq in transitions
    assert any((tmp_path / "tb").rglob("events.out.tfevents*"))

    out = zoo("enjoy", "--algo", algo, "--env", "Pendulum-v1", "-f", str(logs), "--no-render", "-n", "400", cwd=tmp_path)
    assert "Mean reward" in out


def test_shipped_hyperparameters_construct():
    """Every entry of the shipped zoo files builds a model (the paper's settings included)."""
    from stable_baselines3.common.env_util import make_vec_env
    from torch import nn

    from benchmarks.zoo import ZOO_ALGOS

    for algo, name in (("vbppe", "vbppe.yml"), ("ephe_rw", "ephe_rw.yml")):
        entries = yaml.safe_load((ROOT / "benchmarks" / "hyperparams" / name).read_text())
        assert "Pendulum-v1" in entries
        for env_id, params in entries.items():
            if env_id in MUJOCO_ENTRIES and importlib.util.find_spec("mujoco") is None:
                continue  # the `mujoco` extra is not installed
            params = dict(params)
            n_envs = params.pop("n_envs")
            params.pop("n_timesteps")
            params["policy_kwargs"] = eval(params["policy_kwargs"], {"nn": nn})
            model = ZOO_ALGOS[algo](params.pop("policy"), make_vec_env(env_id, n_envs=min(n_envs, 2)), **params)
            assert model.population_size * model.n_eval_episodes >= n_envs
