"""
Scale-out: evaluate the population on a Ray cluster (``pip install "sb3-vbppe[ray]"``).

``RayEvaluator`` plugs into the evaluator seam (:mod:`sb3_vbppe.common.evaluation`); :mod:`sb3_vbppe.distributed.jobs`
is the worker side (no Ray needed to import it).
"""

from sb3_vbppe.distributed.jobs import ChunkResult, GymSlots, PendulumSlots, make_slots, run_jobs
from sb3_vbppe.distributed.ray_evaluator import RayEvaluator, RolloutWorker, WorkerError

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
