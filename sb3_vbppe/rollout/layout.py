"""
Which parameter row each env slot's observation meets in the batched forward
(:class:`~sb3_vbppe.rollout.batched.BatchedNetwork`): the two layouts of the engine, one per way of seeding episodes.

float32 matrix products round differently for different shapes, so a layout fixes a run's arithmetic:

* :class:`VecEnvLayout` (in process, one VecEnv seeded per iteration) takes the cheapest shape for the slots: the
  grouped ``(G, K, in) @ (G, in, out)`` product when every block of ``K`` consecutive slots runs one candidate, else
  one row per slot;
* :class:`JobLayout` (Ray workers, each job seeded on its own) always computes the grouped product over the candidates
  that have a busy slot, with episode ``k`` of a candidate in row ``k`` of its group, so a job's arithmetic does not
  depend on its slot, its worker or the other jobs there (rows without a busy slot are computed and ignored).

Both are rebuilt only when some slot changes task (at episode ends), never per step.
"""

from __future__ import annotations

import numpy as np

from sb3_vbppe.rollout.protocols import RolloutPolicy


class VecEnvLayout:
    """
    The in-process layout over all ``n_envs`` slots of a VecEnv.

    * **grouped**: when ``n_envs`` is a multiple of ``K`` and every block of ``K`` consecutive slots runs one candidate
      (always the case for equal-length episodes), the forward is ``(G, K, in) @ (G, in, out)`` with one weight matrix
      per group (``G = n_envs / K``), which reads ``K`` times less weight memory;
    * **per slot**: otherwise ``(n_envs, 1, in) @ (n_envs, in, out)``, one parameter row per slot.

    :param policy: the network
    :param candidates: the iteration's parameter table ``(J, D)``, float32
    :param n_episodes: ``K``
    :param slot_candidates: the candidate of each slot
    :param allow_grouped: ``False`` always uses the per-slot layout (to compare the two)
    """

    def __init__(
        self,
        policy: RolloutPolicy,
        candidates: np.ndarray,
        n_episodes: int,
        slot_candidates: np.ndarray,
        allow_grouped: bool = True,
    ) -> None:
        self.policy = policy
        self.candidates = candidates
        self.group = n_episodes if allow_grouped and slot_candidates.shape[0] % n_episodes == 0 else 0
        #: the candidate whose parameters each slot uses (idle slots keep their last one)
        self.slot_source = slot_candidates.copy()
        self._rebuild()

    def _groupable(self) -> bool:
        if self.group <= 1:
            return False
        blocks = self.slot_source.reshape(-1, self.group)
        return bool(np.all(blocks == blocks[:, :1]))

    def _rebuild(self) -> None:
        self.grouped = self._groupable()
        index = self.slot_source[:: self.group] if self.grouped else self.slot_source
        self.network = self.policy.batched_network(self.candidates[index])

    def assign(self, slots: np.ndarray, new_candidates: np.ndarray) -> None:
        """Slots ``slots`` now run ``new_candidates``."""
        self.slot_source[slots] = new_candidates
        if self.grouped or self._groupable():
            self._rebuild()  # G rows (or the switch between layouts)
        else:
            self.network.set_rows(slots, self.candidates[new_candidates])  # per slot: just these rows

    def forward(self, features: np.ndarray) -> np.ndarray:
        """Network outputs ``(n_envs, action_dim)`` for flat float32 observations ``(n_envs, obs_dim)``."""
        n_envs, obs_dim = features.shape
        if self.grouped:
            outputs = self.network(features.reshape(-1, self.group, obs_dim))
        else:
            outputs = self.network(features.reshape(n_envs, 1, obs_dim))
        return outputs.reshape(n_envs, -1)


class JobLayout:
    """
    The worker layout of the busy slots: one ``(K, in)`` block per candidate with a busy slot, each busy slot's
    observation in the row of its episode.

    :param policy: the network
    :param table: the chunk's parameter table, float32
    :param n_episodes: ``K``
    :param candidates: the row of ``table`` of each busy slot
    :param episodes: the episode index (``0 .. K - 1``) of each busy slot
    """

    def __init__(
        self, policy: RolloutPolicy, table: np.ndarray, n_episodes: int, candidates: np.ndarray, episodes: np.ndarray
    ) -> None:
        groups, group_of_slot = np.unique(candidates, return_inverse=True)
        self.rows = (group_of_slot.reshape(-1), np.asarray(episodes))
        self.network = policy.batched_network(table[groups])
        self.inputs = np.zeros((len(groups), n_episodes, policy.obs_dim), dtype=np.float32)
        # Whole candidates in slot order (slot i runs episode i % K of group i // K, as a vectorised worker's chunk
        # of equal-length episodes does): the blocks are a reshape of the slots, no scatter and gather needed.
        order = np.arange(len(self.rows[0]))
        self.in_slot_order = self.inputs.shape[0] * n_episodes == order.size and bool(
            np.array_equal(self.rows[0], order // n_episodes) and np.array_equal(self.rows[1], order % n_episodes)
        )

    def forward(self, features: np.ndarray) -> np.ndarray:
        """Network outputs ``(n_busy, action_dim)`` for the busy slots' features ``(n_busy, obs_dim)``."""
        if self.in_slot_order:
            outputs = self.network(features.reshape(self.inputs.shape))
            return outputs.reshape(features.shape[0], -1)
        self.inputs[self.rows] = features
        return self.network(self.inputs)[self.rows]
