"""
Scale-out: evaluate the population on a Ray cluster (``pip install "sb3-vbppe[ray]"``).

``RayEvaluator`` plugs into the evaluator seam (:mod:`sb3_vbppe.rollout.evaluator`); its workers run the rollout
engine's :func:`~sb3_vbppe.rollout.engine.run_jobs` on their own env slots (no Ray needed to import those).
"""

from sb3_vbppe.distributed.ray_evaluator import RayEvaluator, RolloutWorker, WorkerError
from sb3_vbppe.rollout.engine import ChunkResult, run_jobs
from sb3_vbppe.rollout.slots import GymSlots, PendulumSlots, make_slots

__all__ = [
    "ChunkResult",
    "GymSlots",
    "PendulumSlots",
    "RayEvaluator",
    "RolloutWorker",
    "WorkerError",
    "make_slots",
    "run_jobs",
]
