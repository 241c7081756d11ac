"""Vectorised environments for fast population rollouts."""

from sb3_vbppe.envs.pendulum import VecPendulum, evaluate_pendulum, make_vec_pendulum

__all__ = ["VecPendulum", "evaluate_pendulum", "make_vec_pendulum"]
