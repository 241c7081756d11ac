"""Deprecated: moved to :mod:`sb3_vbppe.rollout.batched` (this name goes in the next release)."""

from sb3_vbppe.common._deprecated import moved

__getattr__ = moved(
    __name__, dict.fromkeys(["BatchedNetwork", "NUMPY_ACTIVATIONS", "MAX_BROADCAST_BIAS"], "sb3_vbppe.rollout.batched")
)
