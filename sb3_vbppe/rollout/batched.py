"""
The rollouts' forward: the policy network for a table of ``G`` parameter vectors, in numpy float32.

:class:`BatchedNetwork` unpacks a ``(G, D)`` parameter table once into per-layer contiguous ``(G, in, out)`` weights
and ``(G, 1, out)`` biases, and evaluates ``(G, N, in)`` inputs with ``np.matmul`` into preallocated buffers, in place
(bias add, activation). For small batches the biases are also kept broadcast to the full ``(G, N, out)`` output shape:
adding two contiguous arrays of one shape takes less than half the time of numpy's broadcasting add over the middle
axis, with the same values. It is the same network as :meth:`ParameterPolicy.forward_batched
<sb3_vbppe.common.policies.ParameterPolicy.forward_batched>` (the torch forward used by ``predict``) up to float32
rounding: numpy's products sum in another order than torch's ``baddbmm`` on transposed views. It exists for speed
(``benchmarks/throughput.py`` measures both).

The rollouts do not need autograd or an accelerator (a few thousand rows of a small MLP per step), so this forward runs
on the CPU whatever the policy's device. Activations numpy has (``Tanh``, ``ReLU``) run in numpy; any other
``activation_fn`` is applied through torch on the same memory.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
import torch as th
from torch import nn

#: Largest output buffer (elements) for which a layer's bias is kept broadcast to the full output shape; above it the
#: broadcasting add is used (same values, less memory).
MAX_BROADCAST_BIAS = 1 << 20

#: Activations numpy computes in place: ``function(array)`` overwrites ``array``.
NUMPY_ACTIVATIONS: dict[type[nn.Module], Callable[[np.ndarray], object]] = {
    nn.Tanh: lambda array: np.tanh(array, out=array),
    nn.ReLU: lambda array: np.maximum(array, 0.0, out=array),
}


def _in_place(activation_fn: type[nn.Module]) -> Callable[[np.ndarray], object]:
    """An in-place activation on float32 arrays: numpy's where it has one, else the torch module on the same memory."""
    numpy_fn = NUMPY_ACTIVATIONS.get(activation_fn)
    if numpy_fn is not None:
        return numpy_fn
    module = activation_fn()

    def through_torch(array: np.ndarray) -> None:
        tensor = th.from_numpy(array)
        tensor.copy_(module(tensor))

    return through_torch


class NetworkArchitecture(Protocol):
    """What :class:`BatchedNetwork` needs of a policy: its layers, hidden activation and output squashing."""

    @property
    def layer_sizes(self) -> list[tuple[int, int]]: ...

    @property
    def activation_fn(self) -> type[nn.Module]: ...

    @property
    def squash_output(self) -> bool: ...


class BatchedNetwork:
    """
    The policy's MLP for ``G`` parameter vectors at once: ``outputs[g] = pi(inputs[g], theta_g)``.

    :param policy: the policy (architecture, activation, output squashing)
    :param params: the parameter table ``(G, D)`` (a tensor on any device, or an array); copied
    """

    def __init__(self, policy: NetworkArchitecture, params: th.Tensor | np.ndarray) -> None:
        self.layer_sizes = list(policy.layer_sizes)
        self.weights: list[np.ndarray] = []
        self.biases: list[np.ndarray] = []
        n_rows = int(params.shape[0])
        for n_in, n_out in self.layer_sizes:
            self.weights.append(np.empty((n_rows, n_in, n_out), dtype=np.float32))
            self.biases.append(np.empty((n_rows, 1, n_out), dtype=np.float32))
        #: per batch size ``N``: the layers' output buffers and the biases to add (full-shape or ``(G, 1, out)``)
        self._buffers: dict[int, tuple[list[np.ndarray], list[np.ndarray]]] = {}
        self.set_rows(np.arange(n_rows), params)
        last = len(self.layer_sizes) - 1
        hidden = _in_place(policy.activation_fn)
        squash = NUMPY_ACTIVATIONS[nn.Tanh] if policy.squash_output else None
        #: the in-place function after each layer (``None``: none, the logits of a ``Discrete`` policy)
        self.activations = [hidden if i < last else squash for i in range(len(self.layer_sizes))]

    @property
    def n_rows(self) -> int:
        """``G``, the number of parameter vectors."""
        return self.weights[0].shape[0]

    def set_rows(self, rows: np.ndarray, params: th.Tensor | np.ndarray) -> None:
        """Load ``params`` ``(len(rows), D)`` into rows ``rows`` of the table."""
        if isinstance(params, th.Tensor):
            params = params.detach().cpu().numpy()
        table = np.asarray(params, dtype=np.float32)
        offset = 0
        for (n_in, n_out), weight, bias in zip(self.layer_sizes, self.weights, self.biases, strict=True):
            # theta holds each layer's (out, in) weight row-major (as nn.Linear), then its bias.
            weight[rows] = table[:, offset : offset + n_out * n_in].reshape(-1, n_out, n_in).transpose(0, 2, 1)
            offset += n_out * n_in
            bias[rows] = table[:, offset : offset + n_out].reshape(-1, 1, n_out)
            offset += n_out
        for _, biases in self._buffers.values():  # keep the broadcast biases in step
            for full, bias in zip(biases, self.biases, strict=True):
                if full is not bias:
                    full[rows] = bias[rows]

    def _make_buffers(self, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Output buffers ``(G, n, out)`` per layer, and each layer's bias broadcast to that shape where it is small."""
        buffers = [np.empty((self.n_rows, n, n_out), dtype=np.float32) for _, n_out in self.layer_sizes]
        biases = [
            np.ascontiguousarray(np.broadcast_to(bias, out.shape)) if n > 1 and out.size <= MAX_BROADCAST_BIAS else bias
            for bias, out in zip(self.biases, buffers, strict=True)
        ]
        return buffers, biases

    def __call__(self, inputs: np.ndarray) -> np.ndarray:
        """
        Outputs ``(G, N, action_dim)`` for float32 inputs ``(G, N, obs_dim)``: tanh-squashed actions in ``[-1, 1]``
        for ``Box``, logits for ``Discrete``. The result is a buffer of this object, overwritten by the next call.
        """
        n = inputs.shape[1]
        cached = self._buffers.get(n)
        if cached is None:
            cached = self._buffers[n] = self._make_buffers(n)
        buffers, biases = cached
        hidden = inputs
        for weight, bias, activation, out in zip(self.weights, biases, self.activations, buffers, strict=True):
            np.matmul(hidden, weight, out=out)
            np.add(out, bias, out=out)
            if activation is not None:
                activation(out)
            hidden = out
        return hidden
