"""
Export of the acting policy to ONNX and TorchScript (extra ``export``: ``pip install "sb3-vbppe[export]"``).

:class:`ExportablePolicy` is a plain torch module that does, in torch alone, what
``model.predict(obs, deterministic=True)`` does: the observation preprocessing (SB3's one-hot encoding of
``Discrete``/``MultiDiscrete`` observations, flattening), the observation normalisation with the statistics frozen at
construction, the network for every member of the acting ensemble (or the mean parameters), the ensemble's average
(``Box``) or majority vote (``Discrete``), and the map from the network's outputs to actions (SB3's
``unscale_action`` to the ``Box`` bounds, the argmax for ``Discrete``). :func:`export_onnx` and
:func:`export_torchscript` write it to a file with a dynamic batch dimension; the guide (``docs/guide/export.md``)
shows how to run the files with onnxruntime and ``torch.jit.load``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_vbppe.common.base import ParameterExplorationAlgorithm
from sb3_vbppe.common.policies import ParameterPolicy

#: The observation spaces an :class:`ExportablePolicy` takes (those the policies accept)
SUPPORTED_OBSERVATION_SPACES: tuple[type[spaces.Space], ...] = (
    spaces.Box,
    spaces.Discrete,
    spaces.MultiDiscrete,
    spaces.MultiBinary,
)
#: The ONNX opset :func:`export_onnx` writes by default (torch's ``torch.export``-based exporter needs 18 or newer)
DEFAULT_OPSET = 18
#: The names of the ONNX graph's input and output
ONNX_INPUT_NAME = "observation"
ONNX_OUTPUT_NAME = "action"


def _as_policy(model_or_policy: Any, name: str) -> ParameterPolicy:
    """The :class:`ParameterPolicy` of a VBPPE/EPHE-RW model, or the policy itself; ``TypeError`` for anything else."""
    policy = model_or_policy.policy if isinstance(model_or_policy, ParameterExplorationAlgorithm) else model_or_policy
    if not isinstance(policy, ParameterPolicy):
        raise TypeError(
            f"{name} must be a VBPPE or EPHERW model or their ParameterPolicy (MlpPolicy, LinearPolicy), "
            f"got {type(model_or_policy).__name__}"
        )
    return policy


def _check_observation_space(observation_space: spaces.Space, name: str) -> None:
    if not isinstance(observation_space, SUPPORTED_OBSERVATION_SPACES):
        supported = ", ".join(space.__name__ for space in SUPPORTED_OBSERVATION_SPACES)
        raise ValueError(
            f"{name} has observation space {observation_space}; export supports flat observation spaces only ({supported})"
        )


class ExportablePolicy(nn.Module):
    """
    The acting policy of a VBPPE or EPHE-RW model as a self-contained torch module, for export.

    ``forward(obs)`` equals ``model.predict(obs, deterministic=True)`` for a batch of observations, computed in torch
    only (float32, as ``predict``): observation preprocessing, normalisation, the network, the ensemble's average or
    vote and the output-to-action map are all in the graph. The parameters, the normalisation statistics and the
    action bounds are copied at construction (CPU buffers; move the module with ``.to(device)``): training the model
    further does not change the module.

    * ``Box`` actions: each member's tanh-squashed output, averaged over the members, then SB3's ``unscale_action``
      ``low + 0.5 (a + 1) (high - low)`` (no clipping: ``predict`` does none, the squashed actions are inside the
      bounds). The result has the action space's shape and dtype.
    * ``Discrete`` actions: each member's argmax, then the majority vote with ties to the lowest action (with one
      network, its argmax): ``int64`` actions of shape ``(batch,)``.

    :param model_or_policy: a VBPPE or EPHERW model, or its ``policy`` (a :class:`~sb3_vbppe.common.policies.ParameterPolicy`)
    :param ensemble: act as ``predict`` does, with the acting ensemble ``u*`` (the mean parameters if the policy's
        ``ensemble_size`` is 0); ``False``: the mean-parameter network ``pi(x, E[theta])``, as ``predict`` inside
        ``policy.mean_parameters()``
    :raises TypeError: if ``model_or_policy`` is not a VBPPE/EPHERW model or ``ParameterPolicy``, or ``ensemble`` is not
        a bool
    :raises ValueError: if the observation space is not ``Box``, ``Discrete``, ``MultiDiscrete`` or ``MultiBinary``
    """

    def __init__(self, model_or_policy: ParameterExplorationAlgorithm | ParameterPolicy, ensemble: bool = True) -> None:
        super().__init__()
        policy = _as_policy(model_or_policy, "model_or_policy")
        if not isinstance(ensemble, bool):
            raise TypeError(f"ensemble must be a bool, got {ensemble!r}")
        observation_space, action_space = policy.observation_space, policy.action_space
        _check_observation_space(observation_space, "model_or_policy")
        self.observation_space = observation_space
        self.action_space = action_space
        #: whether the module acts with the ensemble (``False``: the mean parameters)
        self.uses_ensemble = ensemble and policy.ensemble_size > 0
        with th.no_grad():
            params = policy.ensemble if self.uses_ensemble else policy.mean_params.unsqueeze(0)
            params = params.detach().to("cpu", th.float32).clone()
        #: number of parameter vectors evaluated (the ensemble size, or 1)
        self.n_members = int(params.shape[0])

        # Observation preprocessing: SB3's preprocess_obs (one-hot for Discrete/MultiDiscrete), then flattening
        self._obs_shape: tuple[int, ...] = tuple(observation_space.shape or ())
        self._nvec: list[int] = []
        if isinstance(observation_space, spaces.Discrete):
            self._nvec = [int(observation_space.n)]
        elif isinstance(observation_space, spaces.MultiDiscrete):
            self._nvec = [int(n) for n in np.asarray(observation_space.nvec).reshape(-1)]
        self._register_classes(self._nvec)

        self.normalize = policy.obs_normalizer is not None
        self.obs_shift: th.Tensor
        self.obs_scale: th.Tensor
        if policy.obs_normalizer is not None:
            shift, scale = policy.obs_normalizer.shift_and_scale()
            self.register_buffer("obs_shift", th.as_tensor(shift, dtype=th.float32).clone())
            self.register_buffer("obs_scale", th.as_tensor(scale, dtype=th.float32).clone())

        # The layers: per layer the transposed weights (M, in, out) and the biases (M, 1, out), as forward_batched
        self.n_layers = len(policy.layer_sizes)
        for i, (weight, bias) in enumerate(policy.layer_views(params)):
            self.register_buffer(f"weight_{i}", weight.contiguous().clone())
            self.register_buffer(f"bias_{i}", bias.contiguous().clone())
        self.activation = policy.activation_fn()

        self.is_box = isinstance(action_space, spaces.Box)
        self.action_low: th.Tensor
        self.action_high: th.Tensor
        if isinstance(action_space, spaces.Box):
            # predict unscales in numpy: float32 outputs and the bounds' dtype (float64 bounds give float64 actions)
            dtype = th.float64 if action_space.low.dtype == np.float64 else th.float32
            self.register_buffer("action_low", th.as_tensor(action_space.low, dtype=dtype).reshape(-1).clone())
            self.register_buffer("action_high", th.as_tensor(action_space.high, dtype=dtype).reshape(-1).clone())
            self._action_shape: tuple[int, ...] = tuple(action_space.shape)
            self._action_dtype = th.as_tensor(np.zeros((), dtype=action_space.dtype)).dtype
        else:
            assert isinstance(action_space, spaces.Discrete)
            self.n_actions = int(action_space.n)
            self.action_ids: th.Tensor
            self.register_buffer("action_ids", th.arange(self.n_actions, dtype=th.int64))

    def _register_classes(self, nvec: list[int]) -> None:
        for i, n in enumerate(nvec):
            self.register_buffer(f"classes_{i}", th.arange(n, dtype=th.int64))

    def features(self, obs: th.Tensor) -> th.Tensor:
        """Raw observations ``(batch, *obs_shape)`` to the network's (normalised) float32 inputs ``(batch, obs_dim)``."""
        if self._nvec:
            # One-hot by comparison with arange (SB3's F.one_hot, for valid observations), concatenated
            codes = obs.long().reshape(-1, len(self._nvec))
            parts = [(codes[:, i : i + 1] == self.get_buffer(f"classes_{i}")).float() for i in range(len(self._nvec))]
            features = parts[0] if len(parts) == 1 else th.cat(parts, dim=1)
        else:
            features = obs.float().flatten(1)
        if self.normalize:
            features = (features - self.obs_shift) / self.obs_scale
        return features

    def network_outputs(self, features: th.Tensor) -> th.Tensor:
        """Every member's network outputs ``(M, batch, action_dim)``: squashed actions (``Box``) or logits."""
        hidden = features
        for i in range(self.n_layers):
            hidden = th.matmul(hidden, self.get_buffer(f"weight_{i}")) + self.get_buffer(f"bias_{i}")
            if i < self.n_layers - 1:
                hidden = self.activation(hidden)
        return th.tanh(hidden) if self.is_box else hidden

    def forward(self, obs: th.Tensor) -> th.Tensor:
        """
        Actions for a batch of raw observations.

        :param obs: observations ``(batch, *observation_space.shape)``: float32 for ``Box``/``MultiBinary``, integer
            codes for ``Discrete`` (shape ``(batch,)``) and ``MultiDiscrete``
        :return: ``(batch, *action_space.shape)`` actions in the ``Box`` bounds, or ``(batch,)`` int64 ``Discrete`` actions
        """
        outputs = self.network_outputs(self.features(obs))
        if self.is_box:
            # SB3's unscale_action in numpy's order and precision: 0.5 (a + 1) in float32, times the bounds' range
            half = (0.5 * (outputs.mean(dim=0) + 1.0)).to(self.action_low.dtype)
            actions = self.action_low + half * (self.action_high - self.action_low)
            return actions.reshape((-1, *self._action_shape)).to(self._action_dtype)
        if self.n_members == 1:
            return outputs[0].argmax(dim=-1)
        # The members' votes per action (M, batch, n) summed over the members; argmax takes the first (lowest) maximum
        votes = (outputs.argmax(dim=-1, keepdim=True) == self.action_ids).sum(dim=0)
        return votes.argmax(dim=-1)

    def example_input(self, batch_size: int = 2) -> th.Tensor:
        """A batch of observations of the right shape and dtype, for tracing: zeros (clipped into a ``Box``'s bounds)."""
        if self._nvec:
            shape = (batch_size,) if isinstance(self.observation_space, spaces.Discrete) else (batch_size, *self._obs_shape)
            return th.zeros(shape, dtype=th.int64, device=self._device())
        sample = np.zeros(self._obs_shape, dtype=np.float32)
        if isinstance(self.observation_space, spaces.Box):
            sample = np.clip(sample, self.observation_space.low, self.observation_space.high).astype(np.float32)
        return th.as_tensor(sample, device=self._device()).expand(batch_size, *self._obs_shape).clone()

    def _device(self) -> th.device:
        return self.get_buffer("weight_0").device


def _exportable(model: Any, ensemble: bool) -> ExportablePolicy:
    if isinstance(model, ExportablePolicy):
        return model
    policy = _as_policy(model, "model")
    _check_observation_space(policy.observation_space, "model")
    if not isinstance(ensemble, bool):
        raise TypeError(f"ensemble must be a bool, got {ensemble!r}")
    return ExportablePolicy(policy, ensemble=ensemble).eval()


def _check_path(path: Any) -> Path:
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    return Path(path)


def export_onnx(
    model: ParameterExplorationAlgorithm | ParameterPolicy | ExportablePolicy,
    path: str | os.PathLike[str],
    ensemble: bool = True,
    opset: int = DEFAULT_OPSET,
) -> Path:
    """
    Write the acting policy as an ONNX graph, with torch's ``torch.export``-based exporter (needs ``onnx`` and
    ``onnxscript``: the ``export`` extra).

    The graph has one input, ``"observation"`` (``(batch, *observation_space.shape)``, float32, or int64 for
    ``Discrete``/``MultiDiscrete`` observations), and one output, ``"action"``; the batch dimension is dynamic. Its
    actions equal ``model.predict(obs, deterministic=True)`` (see :class:`ExportablePolicy`). The weights are stored
    in the file itself.

    :param model: a VBPPE or EPHERW model, its policy, or an :class:`ExportablePolicy`
    :param path: the ``.onnx`` file to write
    :param ensemble: act with the acting ensemble, as ``predict`` (``False``: the mean parameters); ignored for an
        :class:`ExportablePolicy`
    :param opset: the ONNX opset version (18 or newer)
    :return: the path written
    :raises TypeError: for a ``model`` that is not one of these, or a bad ``path``/``ensemble``/``opset``
    :raises ValueError: for an unsupported observation space or an ``opset`` below 18
    :raises ModuleNotFoundError: without ``onnx``/``onnxscript``
    """
    if isinstance(opset, bool) or not isinstance(opset, int):
        raise TypeError(f"opset must be an int, got {opset!r}")
    if opset < DEFAULT_OPSET:
        raise ValueError(f"opset must be at least {DEFAULT_OPSET} (torch's ONNX exporter), got {opset}")
    module = _exportable(model, ensemble)
    target = _check_path(path)
    for name in ("onnx", "onnxscript"):
        try:
            __import__(name)
        except ModuleNotFoundError as error:
            raise ModuleNotFoundError(
                f'{error}: ONNX export needs the `export` extra (pip install "sb3-vbppe[export]")'
            ) from error
    example = module.example_input(2)
    batch = th.export.Dim("batch", min=1)
    program = th.onnx.export(
        module,
        (example,),
        input_names=[ONNX_INPUT_NAME],
        output_names=[ONNX_OUTPUT_NAME],
        opset_version=opset,
        dynamo=True,
        dynamic_shapes={"obs": {0: batch}},
        verbose=False,
    )
    assert program is not None
    program.save(str(target), external_data=False)
    return target


def export_torchscript(
    model: ParameterExplorationAlgorithm | ParameterPolicy | ExportablePolicy,
    path: str | os.PathLike[str],
    ensemble: bool = True,
) -> Path:
    """
    Write the acting policy as a TorchScript module (``torch.jit.trace`` of :class:`ExportablePolicy`; the forward has
    no data-dependent control flow, so the traced graph is the whole policy, for any batch size). Load it with
    ``torch.jit.load(path)``, without this package; it takes and returns tensors as :meth:`ExportablePolicy.forward`.

    :param model: a VBPPE or EPHERW model, its policy, or an :class:`ExportablePolicy`
    :param path: the file to write (e.g. ``policy.pt``)
    :param ensemble: act with the acting ensemble, as ``predict`` (``False``: the mean parameters); ignored for an
        :class:`ExportablePolicy`
    :return: the path written
    :raises TypeError: for a ``model`` that is not one of these, or a bad ``path``/``ensemble``
    :raises ValueError: for an unsupported observation space
    """
    module = _exportable(model, ensemble)
    target = _check_path(path)
    with th.no_grad():
        traced = th.jit.trace(module, (module.example_input(2),))
    th.jit.save(traced, str(target))
    return target
