"""
An iteration as one transaction of the search state: snapshot, run, then commit or roll back.

The search state is the algorithm's torch modules (the search distribution, the reward model's and the reuse buffer's
state, the acting policy's parameters and observation statistics), its generator (:class:`GeneratorState`) and a few
plain attributes (the iteration count, the last iteration's record). :class:`IterationTransaction` copies them before
an iteration; a callback that stops training, a KeyboardInterrupt or an error during it puts them back exactly, so the
model is as after the last completed iteration and a save made during the iteration stores that state.
``num_timesteps`` is not part of it: the steps were taken (SB3 counts a discarded rollout's steps too).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import torch as th
from torch import nn


class GeneratorState(nn.Module):
    """
    The algorithm's own ``torch.Generator`` with its state in a buffer, so SB3's state-dict path saves and restores it.

    The buffer holds the state at the last completed iteration (:meth:`commit`); the live generator runs ahead during
    an iteration and is put back by :meth:`rollback` or by loading a state dict.
    """

    def __init__(self, seed: int | None = None) -> None:
        super().__init__()
        self.generator = th.Generator()
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(seed)
        self.state: th.Tensor
        self.register_buffer("state", self.generator.get_state())

    def commit(self) -> None:
        """Record the live generator state as the saved one."""
        self.state.copy_(self.generator.get_state())

    def rollback(self) -> None:
        """Return the live generator to the saved state."""
        self.generator.set_state(self.state.cpu())

    def _load_from_state_dict(self, *args: Any, **kwargs: Any) -> None:
        super()._load_from_state_dict(*args, **kwargs)
        self.rollback()


class Snapshotable(Protocol):
    """State kept outside ``state_dict`` (the acting policy's ensemble): copied by ``snapshot``, put back by ``restore``."""

    def snapshot(self) -> Any: ...

    def restore(self, snapshot: Any) -> None: ...


class IterationTransaction:
    """
    The search state as it was before an iteration, to commit or to put back.

    :param owner: the object whose ``attributes`` are part of the state
    :param modules: the torch modules of the state (their state dicts are copied)
    :param policy: the acting policy (its own snapshot)
    :param rng: the generator (committed or rolled back)
    :param attributes: names of plain attributes of ``owner`` (kept by reference: they are replaced, not mutated)
    """

    def __init__(
        self,
        owner: object,
        modules: Mapping[str, nn.Module],
        policy: Snapshotable,
        rng: GeneratorState,
        attributes: Sequence[str] = (),
    ) -> None:
        self.owner = owner
        self.modules = dict(modules)
        self.policy = policy
        self.rng = rng
        self.states = {name: {k: v.clone() for k, v in module.state_dict().items()} for name, module in self.modules.items()}
        self.policy_snapshot = policy.snapshot()
        self.values = {name: getattr(owner, name) for name in attributes}

    def rollback(self) -> None:
        """Put the state back as it was when the transaction began."""
        for name, module in self.modules.items():
            module.load_state_dict(self.states[name])
        self.policy.restore(self.policy_snapshot)
        self.rng.rollback()
        for name, value in self.values.items():
            setattr(self.owner, name, value)

    def commit(self) -> None:
        """Keep the new state: the generator's live state becomes the saved one."""
        self.rng.commit()

    def run(self, step: Callable[[], bool]) -> bool:
        """
        Run ``step``: commit if it returns True, roll back if it returns False (a callback stopped training) or raises
        (and re-raise). Returns what ``step`` returned.
        """
        try:
            completed = step()
        except BaseException:
            self.rollback()
            raise
        if completed:
            self.commit()
        else:
            self.rollback()
        return completed
