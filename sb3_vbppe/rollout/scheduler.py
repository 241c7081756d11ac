"""
The one scheduler of the rollout engine: a list of episode **tasks** over ``n_slots`` env **slots**, the next task to
each slot whose episode ends.

Both engines use it. In process, task ``q`` is job ``q`` of the iteration (episode ``q % K`` of candidate ``q // K``)
and every VecEnv slot steps every time (:func:`~sb3_vbppe.rollout.engine.run_vec_env`); on a Ray worker the tasks are
its chunk's jobs and only busy slots step (:func:`~sb3_vbppe.rollout.engine.run_jobs`). Slots that end an episode in
the same step take the next tasks in slot order; when the tasks run out they go idle (:data:`IDLE`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: Marks a slot with no task (all tasks handed out).
IDLE = -1


class Handover(NamedTuple):
    """What one step changed: the slots whose episode ended, and those of them that start a new task."""

    #: slots whose episode ended at this step (ascending)
    ended: np.ndarray
    #: the task each of them finished
    ended_tasks: np.ndarray
    #: the first of ``ended`` that start a new task (the rest go idle)
    started: np.ndarray
    #: the task each of ``started`` now runs
    started_tasks: np.ndarray


def _frozen_empty() -> np.ndarray:
    empty = np.zeros(0, dtype=np.int64)
    empty.flags.writeable = False
    return empty


#: The handover of a step in which no episode ended (read-only, shared).
NO_HANDOVER = Handover(_frozen_empty(), _frozen_empty(), _frozen_empty(), _frozen_empty())


class EpisodeScheduler:
    """
    Bookkeeping of ``n_tasks`` episode tasks over ``n_slots`` slots; slot ``i`` starts with task ``i``. All per-step
    work is vectorised over the slots.

    :param n_tasks: the number of episodes to run
    :param n_slots: env slots, ``1 <= n_slots <= n_tasks``
    """

    def __init__(self, n_tasks: int, n_slots: int) -> None:
        if not 1 <= n_slots <= n_tasks:
            raise ValueError(f"n_slots must be in [1, n_tasks] = [1, {n_tasks}], got {n_slots}")
        self.n_tasks = n_tasks
        #: episode returns per task (float64)
        self.returns = np.zeros(n_tasks)
        #: episode lengths per task
        self.lengths = np.zeros(n_tasks, dtype=np.int64)
        #: the task each slot runs, or :data:`IDLE`
        self.slot_task = np.arange(n_slots, dtype=np.int64)
        self.slot_return = np.zeros(n_slots)
        self.slot_length = np.zeros(n_slots, dtype=np.int64)
        self.next_task = n_slots
        self.n_done = 0
        #: number of slots without a task
        self.n_idle = 0

    @property
    def finished(self) -> bool:
        """Whether all tasks' episodes are complete."""
        return self.n_done == self.n_tasks

    def busy_slots(self) -> np.ndarray:
        """The slots running a task, ascending."""
        return np.flatnonzero(self.slot_task >= 0)

    def step(self, rewards: np.ndarray, dones: np.ndarray, slots: np.ndarray | None = None) -> Handover:
        """
        Account one step.

        :param rewards: raw rewards of the step, one per slot (``slots=None``) or one per slot of ``slots``
        :param dones: episode ends (terminated or truncated), shaped as ``rewards``
        :param slots: the busy slots that stepped, ascending (``None``: all slots stepped, idle ones included, whose
            rewards are ignored)
        :return: the episodes that ended and the tasks handed out
        """
        if slots is not None:
            self.slot_return[slots] += rewards
            self.slot_length[slots] += 1
            ended = slots[dones]
        elif self.n_idle == 0:
            # Every slot is busy (always, until the first slot runs out of tasks): no masking.
            self.slot_return += rewards
            self.slot_length += 1
            if not dones.any():
                return NO_HANDOVER
            ended = dones.nonzero()[0]
        else:
            active = self.slot_task >= 0
            self.slot_return += np.where(active, rewards, 0.0)
            self.slot_length += active
            ended = np.flatnonzero(dones & active)
        if ended.size == 0:
            return NO_HANDOVER
        tasks = self.slot_task[ended]
        self.returns[tasks] = self.slot_return[ended]
        self.lengths[tasks] = self.slot_length[ended]
        self.slot_return[ended] = 0.0
        self.slot_length[ended] = 0
        self.n_done += ended.size
        n_new = min(ended.size, self.n_tasks - self.next_task)
        started = ended[:n_new]
        new_tasks = np.arange(self.next_task, self.next_task + n_new)
        self.slot_task[started] = new_tasks
        self.slot_task[ended[n_new:]] = IDLE
        self.n_idle += ended.size - n_new
        self.next_task += n_new
        return Handover(ended, tasks, started, new_tasks)
