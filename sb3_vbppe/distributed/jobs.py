"""Deprecated: the worker side moved to :mod:`sb3_vbppe.rollout` (this name goes in the next release)."""

from sb3_vbppe.common._deprecated import moved

__getattr__ = moved(
    __name__,
    dict.fromkeys(["ChunkResult", "run_jobs"], "sb3_vbppe.rollout.engine")
    | dict.fromkeys(
        ["Slots", "GymSlots", "PendulumSlots", "VECTORIZED_SLOTS", "check_vectorized", "make_slots"], "sb3_vbppe.rollout.slots"
    ),
)
