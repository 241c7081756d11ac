"""A ring of the last ``N`` iterations' per-candidate arrays, as module buffers (saved, loaded and rolled back)."""

from __future__ import annotations

import numpy as np
import torch as th
from torch import nn


class IterationRing(nn.Module):
    """
    The last ``n_iterations`` iterations' arrays: for each field, one float64 buffer ``(n_iterations, J, *shape)``,
    plus ``filled`` (how many iterations it holds) and ``head`` (the slot the next one goes to).

    :param n_iterations: ``N`` >= 1
    :param population_size: ``J``
    :param fields: each field's name and per-candidate shape (``()`` for a scalar per candidate)
    """

    filled: th.Tensor
    head: th.Tensor

    def __init__(self, n_iterations: int, population_size: int, fields: dict[str, tuple[int, ...]]) -> None:
        super().__init__()
        self.n_iterations = n_iterations
        self.fields = tuple(fields)
        for name, shape in fields.items():
            self.register_buffer(name, th.zeros(n_iterations, population_size, *shape, dtype=th.float64))
        self.register_buffer("filled", th.zeros((), dtype=th.int64))
        self.register_buffer("head", th.zeros((), dtype=th.int64))

    def add(self, **arrays: np.ndarray) -> None:
        """Keep one iteration's arrays, one per field (the oldest iteration drops out)."""
        slot = int(self.head)
        for name in self.fields:
            getattr(self, name)[slot] = th.as_tensor(arrays[name], dtype=th.float64)
        self.head.fill_((slot + 1) % self.n_iterations)
        self.filled.fill_(min(int(self.filled) + 1, self.n_iterations))

    def slots_newest_first(self) -> list[int]:
        """The slots it holds, newest iteration first."""
        head, filled = int(self.head), int(self.filled)
        return [(head - 1 - age) % self.n_iterations for age in range(filled)]

    def rows(self, name: str, slots: list[int]) -> th.Tensor:
        """A field's rows of ``slots``, one per candidate: ``(len(slots) * J, *shape)``."""
        values: th.Tensor = getattr(self, name)[slots]
        return values.reshape(-1, *values.shape[2:])
