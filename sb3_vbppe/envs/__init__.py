"""Vectorised environments for fast population rollouts."""

from sb3_vbppe.envs.pendulum import VecPendulum, make_vec_pendulum

__all__ = ["VecPendulum", "make_vec_pendulum"]
