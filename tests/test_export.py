"""
Export of the acting policy (:mod:`sb3_vbppe.export`): the ONNX graph (run by onnxruntime), the TorchScript module
(loaded back by ``torch.jit.load``) and the torch module itself give ``model.predict(obs, deterministic=True)``'s
actions, for both algorithms, ``Box`` and ``Discrete`` actions, with and without observation normalisation, the MLP
and the linear policy, the acting ensemble and the mean parameters; after a save and load too.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.common.policies import MlpPolicy
from sb3_vbppe.export import ExportablePolicy, export_onnx, export_torchscript

onnx = pytest.importorskip("onnx", reason='needs the `export` extra (pip install -e ".[export]")')
ort = pytest.importorskip("onnxruntime", reason='needs the `export` extra (pip install -e ".[export]")')
pytest.importorskip("onnxscript", reason='needs the `export` extra (pip install -e ".[export]")')

pytestmark = [
    # torch deprecates TorchScript (torch.jit) in favour of torch.export; the TorchScript export is tested all the same
    pytest.mark.filterwarnings(r"ignore:`torch\.jit\.\w+` is deprecated:DeprecationWarning"),
    # torch.export's own internals (pytree)
    pytest.mark.filterwarnings("ignore:`isinstance.treespec, LeafSpec.` is deprecated:FutureWarning"),
]

#: Box actions (Pendulum's are in [-2, 2]): float32 rounding, as onnxruntime and torch sum the matrix products in other
#: orders than predict (baddbmm, numpy's tanh); measured up to 6e-6 for the paper's [40, 40] ensembles, 5e-7 here
BOX_TOLERANCE = dict(rtol=1e-6, atol=1e-5)
ALGOS = [VBPPE, EPHERW]
ENVS = ["Pendulum-v1", "CartPole-v1"]
_MODELS: dict[tuple, object] = {}


def trained(algo, env_id: str, policy: str, normalize: bool):
    """A tiny model trained for two iterations (J = 4 candidates of K = 4 episodes, 5 acting members), cached."""
    key = (algo, env_id, policy, normalize)
    if key not in _MODELS:
        kwargs = dict(population_size=4, n_eval_episodes=4, ensemble_size=5, normalize_observations=normalize, seed=0)
        if policy == "MlpPolicy":
            kwargs["policy_kwargs"] = dict(net_arch=[8])
        model = algo(policy, make_vec_env(env_id, n_envs=4, seed=0), **kwargs)
        model.learn(1)  # one whole iteration
        model.learn(1, reset_num_timesteps=False)  # and another
        assert model.n_iterations == 2
        _MODELS[key] = model
    return _MODELS[key]


def observations(env_id: str, n_steps: int = 16) -> np.ndarray:
    """A batch of 4 * n_steps observations from random-action episodes (4 envs), and 8 drawn from the space."""
    env = make_vec_env(env_id, n_envs=4, seed=1)
    env.action_space.seed(1)
    env.observation_space.seed(1)
    batch = [env.reset()]
    for _ in range(n_steps - 1):
        batch.append(env.step(np.array([env.action_space.sample() for _ in range(4)]))[0])
    batch += [np.stack([env.observation_space.sample() for _ in range(8)])]
    return np.concatenate(batch).astype(np.float32)


def expected_actions(model, obs: np.ndarray, ensemble: bool) -> np.ndarray:
    if ensemble:
        return model.predict(obs, deterministic=True)[0]
    with model.policy.mean_parameters():
        return model.predict(obs, deterministic=True)[0]


def onnx_actions(path, obs: np.ndarray) -> np.ndarray:
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (actions,) = session.run(None, {"observation": obs})
    return actions


def torchscript_actions(path, obs: np.ndarray) -> np.ndarray:
    module = th.jit.load(str(path))
    with th.no_grad():
        return module(th.as_tensor(obs)).numpy()


def assert_same_actions(actual: np.ndarray, expected: np.ndarray, box: bool) -> None:
    assert actual.shape == expected.shape and actual.dtype == expected.dtype, (actual.shape, actual.dtype, expected.dtype)
    if box:
        np.testing.assert_allclose(actual, expected, **BOX_TOLERANCE)
    else:
        np.testing.assert_array_equal(actual, expected)


@pytest.mark.parametrize("normalize", [False, True], ids=["raw", "normalized"])
@pytest.mark.parametrize("policy", ["MlpPolicy", "LinearPolicy"])
@pytest.mark.parametrize("env_id", ENVS)
@pytest.mark.parametrize("algo", ALGOS, ids=lambda algo: algo.__name__)
def test_exports_act_as_predict(algo, env_id, policy, normalize, tmp_path):
    """
    The torch module, TorchScript and ONNX give the actions of ``predict``: the ensemble's and the mean parameters'
    (the mean parameters' ONNX graph with the MLP only, to keep the module's time down), for a batch and for one.
    """
    model = trained(algo, env_id, policy, normalize)
    box = env_id == "Pendulum-v1"
    obs = observations(env_id)
    if normalize:
        assert float(model.policy.obs_normalizer.count) > 0  # the statistics moved from their start
    for ensemble in (True, False):
        expected = expected_actions(model, obs, ensemble)
        module = ExportablePolicy(model, ensemble=ensemble)
        assert module.n_members == (5 if ensemble else 1)
        with th.no_grad():
            assert_same_actions(module(th.as_tensor(obs)).numpy(), expected, box)
        script_path = export_torchscript(model, tmp_path / f"policy_{ensemble}.pt", ensemble=ensemble)
        # An ONNX export takes about a second: the mean parameters' graph (one network) is checked with the MLP only
        onnx_path = None
        if ensemble or policy == "MlpPolicy":
            onnx_path = export_onnx(model, tmp_path / f"policy_{ensemble}.onnx", ensemble=ensemble)
            onnx.checker.check_model(str(onnx_path))
        for batch in (obs, obs[:1]):  # the batch dimension is dynamic (traced and exported with a batch of 2)
            want = expected if batch is obs else expected_actions(model, batch, ensemble)
            assert_same_actions(torchscript_actions(script_path, batch), want, box)
            if onnx_path is not None:
                assert_same_actions(onnx_actions(onnx_path, batch), want, box)
    if not box:
        # The ensemble votes: for these observations its members disagree somewhere (else the vote is not tested)
        with th.no_grad():
            outputs = ExportablePolicy(model).network_outputs(th.as_tensor(obs))
        assert (outputs.argmax(dim=-1) != outputs.argmax(dim=-1)[:1]).any()


@pytest.mark.parametrize("algo", ALGOS, ids=lambda algo: algo.__name__)
def test_exported_files_round_trip_after_save_and_load(algo, tmp_path):
    """Files exported from a loaded model act as the model before saving and the loaded model."""
    model = trained(algo, "Pendulum-v1", "MlpPolicy", True)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model")
    obs = observations("Pendulum-v1")
    expected = model.predict(obs, deterministic=True)[0]
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], expected)
    assert_same_actions(onnx_actions(export_onnx(loaded, tmp_path / "policy.onnx"), obs), expected, box=True)
    assert_same_actions(torchscript_actions(export_torchscript(loaded, tmp_path / "policy.pt"), obs), expected, box=True)
    # The exports are snapshots: training on does not change a module made before
    module = ExportablePolicy(loaded)
    before = {name: value.clone() for name, value in module.state_dict().items()}
    loaded.set_env(make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    loaded.learn(1, reset_num_timesteps=False)
    assert all(th.equal(before[name], value) for name, value in module.state_dict().items())


def random_policy(observation_space: spaces.Space, action_space: spaces.Space, ensemble_size: int = 7) -> MlpPolicy:
    """A policy with random acting parameters (no training needed to export it)."""
    policy = MlpPolicy(observation_space, action_space, net_arch=[6, 5], ensemble_size=ensemble_size)
    generator = th.Generator().manual_seed(0)
    mean = th.randn(policy.n_params, generator=generator)
    policy.set_acting_params(mean, mean + th.randn(ensemble_size, policy.n_params, generator=generator))
    return policy


OTHER_SPACES = {
    "discrete-obs": (spaces.Discrete(5), spaces.Discrete(3)),
    "multidiscrete-obs": (spaces.MultiDiscrete([3, 2, 4]), spaces.Discrete(4)),
    "multibinary-obs": (spaces.MultiBinary(4), spaces.Box(-1.0, 2.0, (2,), dtype=np.float32)),
    "box-2d-float64-actions": (
        spaces.Box(-1.0, 1.0, (2, 3), dtype=np.float32),
        spaces.Box(np.array([[-1.0, 0.0], [-3.0, 5.0]]), np.array([[1.0, 0.5], [3.0, 9.0]]), dtype=np.float64),
    ),
}


@pytest.mark.parametrize("name", list(OTHER_SPACES))
def test_other_spaces_export(name, tmp_path):
    """One-hot observations (Discrete, MultiDiscrete), MultiBinary, a 2-D observation, 2-D float64 Box actions."""
    observation_space, action_space = OTHER_SPACES[name]
    policy = random_policy(observation_space, action_space)
    observation_space.seed(0)
    obs = np.stack([observation_space.sample() for _ in range(40)])
    obs = obs.astype(np.int64 if isinstance(observation_space, (spaces.Discrete, spaces.MultiDiscrete)) else np.float32)
    box = isinstance(action_space, spaces.Box)
    for ensemble in (True, False):
        expected = expected_actions_of_policy(policy, obs, ensemble)
        with th.no_grad():
            assert_same_actions(ExportablePolicy(policy, ensemble=ensemble)(th.as_tensor(obs)).numpy(), expected, box)
        if ensemble:  # ONNX of the ensemble only (the one-network graphs: test_exports_act_as_predict)
            assert_same_actions(onnx_actions(export_onnx(policy, tmp_path / "p.onnx"), obs), expected, box)
        script = export_torchscript(policy, tmp_path / "p.pt", ensemble=ensemble)
        assert_same_actions(torchscript_actions(script, obs), expected, box)


def expected_actions_of_policy(policy, obs, ensemble):
    if ensemble:
        return policy.predict(obs, deterministic=True)[0]
    with policy.mean_parameters():
        return policy.predict(obs, deterministic=True)[0]


def test_ensemble_size_zero_acts_with_the_mean_parameters():
    policy = random_policy(spaces.Box(-1.0, 1.0, (3,), dtype=np.float32), spaces.Discrete(4), ensemble_size=0)
    obs = np.random.default_rng(0).normal(size=(30, 3)).astype(np.float32)
    module = ExportablePolicy(policy)
    assert module.n_members == 1 and not module.uses_ensemble
    with th.no_grad():
        np.testing.assert_array_equal(module(th.as_tensor(obs)).numpy(), policy.predict(obs)[0])
    state, mean_state = module.state_dict(), ExportablePolicy(policy, ensemble=False).state_dict()
    assert all(th.equal(value, mean_state[name]) for name, value in state.items())


def test_bad_arguments_are_named():
    model = trained(VBPPE, "Pendulum-v1", "MlpPolicy", False)
    with pytest.raises(TypeError, match=r"model_or_policy must be a VBPPE or EPHERW model.*got PPO"):
        ExportablePolicy(PPO("MlpPolicy", "Pendulum-v1", n_steps=64))
    with pytest.raises(TypeError, match=r"model must be a VBPPE or EPHERW model.*got str"):
        export_onnx("model.zip", "policy.onnx")
    with pytest.raises(TypeError, match=r"model must be a VBPPE or EPHERW model.*got Sequential"):
        export_torchscript(th.nn.Sequential(), "policy.pt")
    with pytest.raises(TypeError, match=r"ensemble must be a bool, got 1"):
        ExportablePolicy(model, ensemble=1)
    with pytest.raises(TypeError, match=r"ensemble must be a bool"):
        export_torchscript(model, "policy.pt", ensemble="yes")
    with pytest.raises(TypeError, match=r"path must be a str or os.PathLike, got int"):
        export_torchscript(model, 3)
    with pytest.raises(TypeError, match=r"opset must be an int, got 17.0"):
        export_onnx(model, "policy.onnx", opset=17.0)
    with pytest.raises(ValueError, match=r"opset must be at least 18"):
        export_onnx(model, "policy.onnx", opset=17)
    # The policies refuse Dict observations at construction; a policy given one afterwards is refused by the export
    policy = random_policy(spaces.Box(-1.0, 1.0, (3,), dtype=np.float32), spaces.Discrete(2))
    policy.observation_space = spaces.Dict({"x": spaces.Box(-1.0, 1.0, (3,))})
    with pytest.raises(ValueError, match=r"model_or_policy has observation space Dict.*flat observation spaces only"):
        ExportablePolicy(policy)
    with pytest.raises(ValueError, match=r"model has observation space Dict"):
        export_onnx(policy, "policy.onnx")


def test_exported_module_runs_an_episode():
    """The torch module drives a gymnasium env (single observations as batches of one) as ``predict`` does, step by step."""
    model = trained(EPHERW, "CartPole-v1", "MlpPolicy", True)
    module = ExportablePolicy(model)
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        with th.no_grad():
            action = int(module(th.as_tensor(obs[None], dtype=th.float32))[0])
        assert action == int(model.predict(obs, deterministic=True)[0])
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
