"""
rl-baselines3-zoo with VBPPE and EPHE-RW registered, without forking it.

The two algorithms are added to rl_zoo3's algorithm table before its argument parser runs, so every zoo option
works as usual and runs land in the zoo's layout (``logs/<algo>/<env>_<n>/``: monitor csv, ``evaluations.npz``,
TensorBoard with ``-tb``, ``<env>/config.yml``, the saved model):

    pip install -e ".[zoo]"
    python -m benchmarks.zoo --algo vbppe --env Pendulum-v1 -conf benchmarks/hyperparams/vbppe.yml --seed 0
    python -m benchmarks.zoo enjoy --algo vbppe --env Pendulum-v1 -f logs --no-render -n 1000

The algorithm names are ``vbppe`` and ``ephe_rw``. The zoo steps gymnasium envs through ``DummyVecEnv``
(4.8e4-6.5e4 steps/s for 676 Pendulums here, benchmarks/results/); the paper-scale experiment uses
``benchmarks/paper.py`` and the vectorised Pendulum instead.
"""

from __future__ import annotations

import sys

from sb3_vbppe import EPHERW, VBPPE

#: The names under which the algorithms are registered in rl_zoo3
ZOO_ALGOS = {"vbppe": VBPPE, "ephe_rw": EPHERW}


def register() -> None:
    """Add VBPPE and EPHE-RW to rl_zoo3's algorithm table (idempotent)."""
    from rl_zoo3.utils import ALGOS

    ALGOS.update(ZOO_ALGOS)  # type: ignore[arg-type]


def main(argv: list[str] | None = None) -> None:
    """``python -m benchmarks.zoo [enjoy] <rl_zoo3 arguments>``: train (default) or enjoy."""
    argv = list(sys.argv[1:] if argv is None else argv)
    register()
    command = "train"
    if argv and argv[0] in ("train", "enjoy"):
        command = argv.pop(0)
    sys.argv = [f"rl_zoo3 {command}", *argv]
    if command == "enjoy":
        from rl_zoo3.enjoy import enjoy

        enjoy()
    else:
        from rl_zoo3.train import train

        train()


if __name__ == "__main__":
    main()
