"""
The rollout engine: evaluate a population of parameter vectors for ``K`` complete episodes each, in one batched forward
per step, in process (:func:`run_vec_env`) or on a worker's own envs (:func:`run_jobs`, what a Ray actor runs).

It holds the scheduler (:mod:`~sb3_vbppe.rollout.scheduler`), the parameter layouts (:mod:`~sb3_vbppe.rollout.layout`),
the batched numpy forward (:mod:`~sb3_vbppe.rollout.batched`), the observation moments
(:mod:`~sb3_vbppe.rollout.moments`), the workers' env slots (:mod:`~sb3_vbppe.rollout.slots`) and the evaluator seam
(:mod:`~sb3_vbppe.rollout.evaluator`). It imports nothing of the algorithms: they reach it through
:class:`~sb3_vbppe.rollout.protocols.RolloutPolicy` and :class:`~sb3_vbppe.rollout.protocols.RolloutSink`.
"""

from sb3_vbppe.rollout.batched import BatchedNetwork
from sb3_vbppe.rollout.engine import JOB_SEED_MODULUS, ChunkResult, PopulationResult, job_seeds, run_jobs, run_vec_env
from sb3_vbppe.rollout.evaluator import Evaluator, InProcessEvaluator, PopulationRequest
from sb3_vbppe.rollout.layout import JobLayout, VecEnvLayout
from sb3_vbppe.rollout.moments import JobMoments, ObservationMoments, RolloutInputs, moments_from_sums
from sb3_vbppe.rollout.protocols import RolloutPolicy, RolloutSink
from sb3_vbppe.rollout.scheduler import IDLE, EpisodeScheduler, Handover
from sb3_vbppe.rollout.slots import VECTORIZED_SLOTS, GymSlots, PendulumSlots, Slots, check_vectorized, make_slots

__all__ = [
    "IDLE",
    "JOB_SEED_MODULUS",
    "VECTORIZED_SLOTS",
    "BatchedNetwork",
    "ChunkResult",
    "EpisodeScheduler",
    "Evaluator",
    "GymSlots",
    "Handover",
    "InProcessEvaluator",
    "JobLayout",
    "JobMoments",
    "ObservationMoments",
    "PendulumSlots",
    "PopulationRequest",
    "PopulationResult",
    "RolloutInputs",
    "RolloutPolicy",
    "RolloutSink",
    "Slots",
    "VecEnvLayout",
    "check_vectorized",
    "job_seeds",
    "make_slots",
    "moments_from_sums",
    "run_jobs",
    "run_vec_env",
]
