"""
How ``tests/data/vbppe_020_*.sb3`` and ``tests/data/vbppe_020_continued.npz`` were made: models saved by the 0.2.0 code
(commit c65a234, the last before the 0.3.0 reward models) with its spelling of the reward model, for
``tests/test_reward_models.py``'s check that such files still load and resume exactly. Run from the repository root,
with the 0.2.0 code first on the path (a worktree of that commit)::

    git worktree add <dir> c65a234
    PYTHONPATH=<dir> python tests/data/make_files_020.py
    git worktree remove <dir>

Each case trains 3 iterations of a tiny model and is saved (``vbppe_020_<case>.sb3``: the zip file SB3 writes, under
another suffix as git ignores ``*.zip``); the same model then trains 2 more, and what it ends with (the search state
and the reward model's buffers) goes into ``vbppe_020_continued.npz`` with the machine's fingerprint
(:func:`tests.recorded_runs.machine_fingerprint`): runs repeat bit for bit only on the machine that made them.
"""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np

from sb3_vbppe import VBPPE
from sb3_vbppe.envs import make_vec_pendulum
from tests.recorded_runs import machine_fingerprint

DATA = pathlib.Path(__file__).parent
TINY: dict[str, Any] = dict(population_size=4, ensemble_size=3, policy_kwargs=dict(net_arch=[4]), seed=0)
#: case: (n_envs, steps of one iteration, the 0.2.0 keyword arguments)
CASES_020: dict[str, tuple[int, int, dict[str, Any]]] = {
    "replicates": (16, 4 * 4 * 200, dict(n_eval_episodes=4)),
    "regression": (4, 4 * 200, dict(n_eval_episodes=1, reward_model="regression", reward_history=2)),
    "independent": (
        6,
        (4 + 2) * 200,
        dict(
            n_eval_episodes=1,
            reward_model="regression",
            reward_model_kwargs=dict(kernel="independent", noise_probes=2, noise_pool=3, noise_scale=0.5),
            common_random_numbers=True,
        ),
    ),
}


def outcome(model: Any) -> dict[str, np.ndarray]:
    """The search state and the reward model's buffers, as the 0.2.0 model holds them (by their 0.2.0 names)."""
    out = {f"search_distribution.{k}": v.numpy().copy() for k, v in model.search_distribution.state_dict().items()}
    out["rng.state"] = model.rng.state.numpy().copy()
    out["num_timesteps"] = np.array([model.num_timesteps])
    for name in ("reward_buffer", "noise_buffer"):
        buffer = getattr(model, name, None)
        if buffer is not None:
            out |= {f"{name}.{k}": v.numpy().copy() for k, v in buffer.state_dict().items()}
    return out


def main() -> None:
    import sb3_vbppe

    assert sb3_vbppe.__version__ == "0.2.0" and hasattr(VBPPE, "_reward_estimate"), "run this on the 0.2.0 code"
    arrays: dict[str, np.ndarray] = {"fingerprint": np.array(machine_fingerprint())}
    for case, (n_envs, iteration, kwargs) in CASES_020.items():
        model = VBPPE("MlpPolicy", make_vec_pendulum(n_envs, seed=0), **TINY, **kwargs).learn(3 * iteration)
        model.save(DATA / f"vbppe_020_{case}.sb3")
        model.learn(2 * iteration, reset_num_timesteps=False)
        arrays |= {f"{case}/{key}": value for key, value in outcome(model).items()}
    np.savez_compressed(DATA / "vbppe_020_continued.npz", **arrays)


if __name__ == "__main__":
    main()
