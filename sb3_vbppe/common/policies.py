"""
The deterministic MLP policy ``u = pi(x, theta)`` whose flat weight vector ``theta`` is searched over.

The network is an SB3-style MLP (``net_arch``, ``activation_fn``); ``theta`` is laid out exactly as
``torch.nn.utils.parameters_to_vector`` lays out the parameters of the equivalent ``nn.Sequential`` (per layer: the
``(out, in)`` weight row-major, then the bias), so :meth:`ParameterPolicy.make_network` can export any ``theta`` as a
plain torch module.

The policy holds no trainable parameters, only buffers: the **acting ensemble** (``M = ensemble_size`` parameter vectors
drawn from the search distribution after each update) and the search distribution's **location**. The ensemble may be
given as a deferred draw (:meth:`ParameterPolicy.set_acting_params`): it is then drawn the first time anything reads it
(``predict``, ``policy.ensemble``, ``state_dict`` and so saving), so training that never acts between updates does not
pay for ``M * D`` draws per iteration. It acts with the
ensemble average ``u*(x) = (1/M) sum_m pi(x, theta_m)``, the Monte Carlo estimate of the paper's
``u* = E_p(theta)[pi(x, theta)]`` (section II.A), or with ``pi(x, E[theta])`` when ``ensemble_size=0``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_flattened_obs_dim, is_image_space
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn

from sb3_vbppe.common.obs_norm import ObservationNormalizer
from sb3_vbppe.common.validation import check_int
from sb3_vbppe.rollout.batched import NUMPY_ACTIVATIONS, BatchedNetwork

#: The paper's network (section IV): two hidden layers of 40 units with tanh.
DEFAULT_NET_ARCH = (40, 40)
#: Default number of sampled parameter vectors averaged when acting (the Monte Carlo size of ``u*``).
DEFAULT_ENSEMBLE_SIZE = 32


#: The action spaces both algorithms accept (``Box`` must also have finite bounds: :func:`check_spaces`), passed to
#: SB3's ``BaseAlgorithm`` as ``supported_action_spaces``
SUPPORTED_ACTION_SPACES: tuple[type[spaces.Space], ...] = (spaces.Box, spaces.Discrete)


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """
    Reject spaces the parameter-space algorithms do not support, with a clear error (at construction).

    Supported: ``Box`` actions with finite bounds (outputs squashed to the bounds) and ``Discrete`` actions (argmax);
    any non-image observation space that SB3's ``FlattenExtractor`` flattens (``Box``, ``Discrete``, ``MultiDiscrete``,
    ``MultiBinary``).
    """
    if isinstance(action_space, spaces.Box):
        if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
            raise ValueError(f"Box action spaces must have finite bounds (outputs are squashed to them), got {action_space}")
    elif not isinstance(action_space, SUPPORTED_ACTION_SPACES):
        raise ValueError(f"action space must be gymnasium.spaces.Box or Discrete, got {action_space}")
    if isinstance(observation_space, (spaces.Dict, spaces.Tuple)):
        raise ValueError(f"Dict and Tuple observation spaces are not supported by MlpPolicy, got {observation_space}")
    if is_image_space(observation_space, check_channels=False):
        raise ValueError(
            f"image observations are not supported by MlpPolicy (a flat MLP over pixels), got {observation_space}"
        )


class ParameterPolicy(BasePolicy):
    """
    Deterministic MLP policy evaluated for many parameter vectors at once.

    :param observation_space: observation space
    :param action_space: ``Box`` (finite bounds) or ``Discrete``
    :param net_arch: hidden layer sizes (default: the paper's ``[40, 40]``)
    :param activation_fn: activation between layers (default: the paper's ``nn.Tanh``)
    :param ensemble_size: number ``M`` of parameter vectors averaged by :meth:`predict`; 0 acts with the mean parameters
    :param normalize_observations: normalise the network's inputs with running statistics, ARS-style
        (:mod:`sb3_vbppe.common.obs_norm`); the algorithm updates them after each iteration
    :param normalize_images: passed to SB3's preprocessing (images are rejected anyway)
    """

    features_extractor: FlattenExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ensemble_size: int = DEFAULT_ENSEMBLE_SIZE,
        normalize_observations: bool = False,
        normalize_images: bool = True,
    ) -> None:
        check_spaces(observation_space, action_space)
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class=FlattenExtractor,
            normalize_images=normalize_images,
            squash_output=isinstance(action_space, spaces.Box),
        )
        net_arch = list(DEFAULT_NET_ARCH) if net_arch is None else list(net_arch)
        for i, width in enumerate(net_arch):
            check_int(f"net_arch[{i}]", width, low=1)
        if not (isinstance(activation_fn, type) and issubclass(activation_fn, nn.Module)):
            raise TypeError(f"activation_fn must be an nn.Module class such as th.nn.Tanh, got {activation_fn!r}")
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.ensemble_size = check_int("ensemble_size", ensemble_size, low=0)
        if not isinstance(normalize_observations, bool):
            raise TypeError(f"normalize_observations must be a bool, got {normalize_observations!r}")
        self.normalize_observations = normalize_observations
        self.features_extractor = FlattenExtractor(observation_space)
        self.obs_dim = get_flattened_obs_dim(observation_space)
        if isinstance(action_space, spaces.Box):
            self.action_dim = int(np.prod(action_space.shape))
        else:
            assert isinstance(action_space, spaces.Discrete)
            self.action_dim = int(action_space.n)
        self.activation = activation_fn()
        #: ``(-1, *shape)`` of a ``Box`` action space (``None`` for ``Discrete``), its dtype and bounds as
        #: :meth:`to_env_actions` uses them
        self._box_shape: tuple[int, ...] | None = None
        if isinstance(action_space, spaces.Box):
            self._box_shape = (-1, *action_space.shape)
            self._action_dtype = action_space.dtype
            self._low = action_space.low
            self._half_range = 0.5 * (action_space.high - action_space.low)
        #: ``(in, out)`` of each linear layer, input to output
        widths = [self.obs_dim, *net_arch, self.action_dim]
        self.layer_sizes: list[tuple[int, int]] = list(itertools.pairwise(widths))
        #: number of policy parameters ``D``
        self.n_params = sum(n_in * n_out + n_out for n_in, n_out in self.layer_sizes)
        self.ensemble: th.Tensor
        self.mean_params: th.Tensor
        self.register_buffer("ensemble", th.zeros(self.ensemble_size, self.n_params))
        self.register_buffer("mean_params", th.zeros(self.n_params))
        #: a deferred draw of the acting ensemble, made on first use (see :meth:`set_acting_params`)
        self._pending_ensemble: Callable[[], th.Tensor] | None = None
        #: the running observation statistics (``None`` without ``normalize_observations``)
        self.obs_normalizer = ObservationNormalizer(self.obs_dim) if normalize_observations else None

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            ensemble_size=self.ensemble_size,
            normalize_observations=self.normalize_observations,
        )
        return data

    @property
    def device(self) -> th.device:
        """The device of the buffers (this policy has no ``nn.Parameter``)."""
        return self.mean_params.device

    # --- the network ------------------------------------------------------------------------------------------------

    def forward_batched(self, params: th.Tensor, features: th.Tensor) -> th.Tensor:
        """
        Evaluate ``G`` parameter vectors on ``G`` groups of ``N`` inputs in one pass of batched matrix products.

        :param params: parameter vectors, shape ``(G, D)``
        :param features: flat observations, shape ``(G, N, obs_dim)`` (use ``expand`` to share one batch)
        :return: outputs ``(G, N, action_dim)``: tanh-squashed actions in ``[-1, 1]`` for ``Box``, logits for ``Discrete``
        """
        return self.forward_layers(self.layer_views(params), features)

    def layer_views(self, params: th.Tensor) -> list[tuple[th.Tensor, th.Tensor]]:
        """
        Per layer, views into ``params`` ``(G, D)``: the transposed weights ``(G, in, out)`` and the biases
        ``(G, 1, out)``. Computing them once per parameter table keeps the per-step work to the matrix products.
        """
        views = []
        offset = 0
        for n_in, n_out in self.layer_sizes:
            weight = params[:, offset : offset + n_out * n_in].view(-1, n_out, n_in).transpose(1, 2)
            offset += n_out * n_in
            views.append((weight, params[:, offset : offset + n_out].unsqueeze(1)))
            offset += n_out
        return views

    def forward_layers(self, views: list[tuple[th.Tensor, th.Tensor]], features: th.Tensor) -> th.Tensor:
        """:meth:`forward_batched` from precomputed :meth:`layer_views`."""
        hidden = features
        last = len(views) - 1
        for i, (weight, bias) in enumerate(views):
            hidden = th.baddbmm(bias, hidden, weight)
            if i < last:
                hidden = self._activate(hidden, self.activation_fn)
        return self._activate(hidden, nn.Tanh) if self.squash_output else hidden

    def _activate(self, hidden: th.Tensor, activation_fn: type[nn.Module]) -> th.Tensor:
        """
        Apply the activation; in place through numpy for CPU tensors outside autograd when numpy has the function
        (numpy's float32 tanh is faster than torch's on CPU builds; ``benchmarks/throughput.py`` times the forward).
        """
        numpy_fn = NUMPY_ACTIVATIONS.get(activation_fn)
        if numpy_fn is not None and hidden.device.type == "cpu" and not hidden.requires_grad:
            array = hidden.numpy()
            numpy_fn(array)
            return hidden
        # Only the hidden activation and the output squash (tanh) come here.
        return self.activation(hidden) if activation_fn is self.activation_fn else th.tanh(hidden)

    def make_network(self, theta: th.Tensor | np.ndarray | None = None) -> nn.Sequential:
        """
        The equivalent plain ``nn.Sequential`` (``Linear`` layers, activations, a final ``Tanh`` for ``Box``) loaded
        with ``theta`` (default: the mean parameters). It takes flat observations and returns squashed actions/logits.
        """
        layers: list[nn.Module] = []
        for i, (n_in, n_out) in enumerate(self.layer_sizes):
            layers.append(nn.Linear(n_in, n_out))
            if i < len(self.layer_sizes) - 1:
                layers.append(self.activation_fn())
        if self.squash_output:
            layers.append(nn.Tanh())
        if self.obs_normalizer is not None:
            shift, scale = self.obs_normalizer.shift_and_scale()
            layers.insert(0, _Standardize(th.as_tensor(shift), th.as_tensor(scale)))
        network = nn.Sequential(*layers)
        vector = self.mean_params if theta is None else th.as_tensor(theta, dtype=th.float32)
        nn.utils.vector_to_parameters(vector.detach().cpu().float(), network.parameters())
        return network.to(self.device)

    def obs_to_features(self, observation: np.ndarray) -> th.Tensor:
        """Batched raw observations (numpy) to flat float features ``(n, obs_dim)`` on the policy's device."""
        obs = th.as_tensor(observation, device=self.device)
        return self.extract_features(obs, self.features_extractor).float()

    def obs_to_array(self, observation: np.ndarray) -> np.ndarray:
        """
        Batched raw observations to flat float32 features ``(n, obs_dim)`` as a numpy array (the rollouts' input);
        the same values as :meth:`obs_to_features`, without a round trip through torch for ``Box`` observations.
        """
        if isinstance(self.observation_space, spaces.Box):
            array = np.asarray(observation, dtype=np.float32)
            return array.reshape(array.shape[0], self.obs_dim)
        return self.obs_to_features(observation).cpu().numpy()

    def batched_network(self, params: th.Tensor | np.ndarray) -> BatchedNetwork:
        """The numpy forward of the rollouts for a ``(G, D)`` parameter table (see :mod:`sb3_vbppe.rollout.batched`)."""
        return BatchedNetwork(self, params)

    def to_env_actions(self, outputs: th.Tensor | np.ndarray) -> np.ndarray:
        """
        Network outputs ``(n, action_dim)`` to actions a VecEnv accepts: unscaled to the ``Box`` bounds, or the argmax.
        """
        if isinstance(outputs, th.Tensor):
            outputs = outputs.cpu().numpy()
        if self._box_shape is not None:
            # SB3's unscale_action, low + 0.5 (a + 1) (high - low), with the same rounding (halving is exact), in place
            actions = np.add(outputs.reshape(self._box_shape), 1.0)
            if actions.dtype == self._half_range.dtype:
                np.multiply(actions, self._half_range, out=actions)
                np.add(actions, self._low, out=actions)
            else:
                actions = actions * self._half_range + self._low
            return actions.astype(self._action_dtype, copy=False)
        return outputs.argmax(axis=-1)

    # --- acting -----------------------------------------------------------------------------------------------------

    def set_acting_params(self, mean: th.Tensor, ensemble: th.Tensor | Callable[[], th.Tensor]) -> None:
        """
        Store the search distribution's location ``(D,)`` and the acting ensemble ``(M, D)`` (cast to float32).

        :param mean: the location
        :param ensemble: the ensemble, or a deferred draw: a callable returning it, called once, the first time the
            ensemble is read (``predict``, ``policy.ensemble``, ``state_dict``); it must return the same tensor
            whenever it is called (a seeded draw from a frozen copy of the distribution)
        """
        if mean.shape != self.mean_params.shape:
            raise ValueError(f"expected mean {tuple(self.mean_params.shape)}, got {tuple(mean.shape)}")
        self.mean_params.copy_(mean)
        if isinstance(ensemble, th.Tensor):
            self._store_ensemble(ensemble)
            self._pending_ensemble = None
        else:
            self._pending_ensemble = ensemble

    def _store_ensemble(self, ensemble: th.Tensor) -> None:
        buffer = self._buffers["ensemble"]
        assert buffer is not None
        if ensemble.shape != buffer.shape:
            raise ValueError(f"expected ensemble {tuple(buffer.shape)}, got {tuple(ensemble.shape)}")
        buffer.copy_(ensemble)

    def _materialize_ensemble(self) -> None:
        """Make a deferred ensemble draw now (no-op if there is none)."""
        draw = self._pending_ensemble
        if draw is not None:
            self._store_ensemble(draw())
            self._pending_ensemble = None

    def __getattr__(self, name: str) -> Any:
        # Buffers are reached through nn.Module.__getattr__: reading the ensemble first makes any deferred draw.
        if name == "ensemble" and self.__dict__.get("_pending_ensemble") is not None:
            self._materialize_ensemble()
        return super().__getattr__(name)

    def _save_to_state_dict(self, destination: dict[str, Any], prefix: str, keep_vars: bool) -> None:
        self._materialize_ensemble()  # a saved policy holds the ensemble it acts with
        super()._save_to_state_dict(destination, prefix, keep_vars)

    def _load_from_state_dict(self, *args: Any, **kwargs: Any) -> None:
        self._pending_ensemble = None  # the loaded ensemble replaces any deferred draw
        super()._load_from_state_dict(*args, **kwargs)

    def snapshot(self) -> tuple[dict[str, th.Tensor], Callable[[], th.Tensor] | None]:
        """A copy of the buffers and any deferred ensemble draw, without making the draw (for :meth:`restore`)."""
        pending, self._pending_ensemble = self._pending_ensemble, None
        try:
            state = {name: value.clone() for name, value in self.state_dict().items()}
        finally:
            self._pending_ensemble = pending
        return state, pending

    def restore(self, snapshot: tuple[dict[str, th.Tensor], Callable[[], th.Tensor] | None]) -> None:
        """Return to a :meth:`snapshot`."""
        state, pending = snapshot
        self.load_state_dict(state)
        self._pending_ensemble = pending

    @contextmanager
    def mean_parameters(self) -> Iterator[None]:
        """Inside the block, act with the mean parameters ``pi(x, E[theta])`` instead of the ensemble."""
        saved = self.ensemble_size
        self.ensemble_size = 0
        try:
            yield
        finally:
            self.ensemble_size = saved

    def _acting_params(self) -> th.Tensor:
        return self.ensemble if self.ensemble_size > 0 else self.mean_params.unsqueeze(0)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """
        Ensemble action for a batch of observations. The policy is deterministic: ``deterministic`` is ignored (as in
        SB3's TD3 and sb3-contrib's ARS); exploration happens in parameter space, during training only.

        ``Box``: the mean of the members' squashed actions (then unscaled to the bounds by :meth:`predict`), which equals
        the mean of their actions in env units. ``Discrete``: the members' majority vote (ties to the lowest action).
        """
        del deterministic
        features = self.extract_features(observation, self.features_extractor).float()
        if self.obs_normalizer is not None:
            features = self.obs_normalizer.normalize_tensor(features)
        params = self._acting_params()
        outputs = self.forward_batched(params, features.unsqueeze(0).expand(params.shape[0], -1, -1))
        if self.squash_output:
            return outputs.mean(dim=0)
        votes = nn.functional.one_hot(outputs.argmax(dim=-1), self.action_dim).sum(dim=0)
        return votes.argmax(dim=-1)

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)


class _Standardize(nn.Module):
    """``(x - shift) / scale``, the observation normalisation in an exported network."""

    shift: th.Tensor
    scale: th.Tensor

    def __init__(self, shift: th.Tensor, scale: th.Tensor) -> None:
        super().__init__()
        self.register_buffer("shift", shift)
        self.register_buffer("scale", scale)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return (x - self.shift) / self.scale


class LinearPolicy(ParameterPolicy):
    """
    The policy without hidden layers, ``u = tanh(W x + b)`` scaled to the action bounds (ARS's linear policy has the
    same parameters, but clips ``W x + b`` to the bounds instead of squashing it). Any ``net_arch`` other than ``[]``
    is rejected: use ``MlpPolicy`` for hidden layers.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, **kwargs: Any) -> None:
        net_arch = kwargs.pop("net_arch", None)
        if net_arch:  # None and [] are both the linear network
            raise ValueError(f"LinearPolicy has no hidden layers; got net_arch={net_arch!r} (use MlpPolicy)")
        super().__init__(observation_space, action_space, net_arch=[], **kwargs)


#: SB3's name for the MLP policy of these algorithms.
MlpPolicy = ParameterPolicy
