"""
Every seed's run is bit for bit what it was when it was recorded: ``tests/data/recorded_runs.npz`` at commit 139a05f
(before the rollout engine was merged into :mod:`sb3_vbppe.rollout`) on one machine, ``recorded_runs_c65a234.npz`` at
commit c65a234 (before the 0.3.0 redesign, with the reward models' cases in their 0.2.0 spelling) on another, and
``recorded_runs_c65a234_m3.npz`` at the same commit on a third. Each
machine replays the recording made on it; the Ray cases are replayed in ``tests/test_distributed.py``. See
:mod:`tests.recorded_runs` for the cases and for how to record them again.
"""

import warnings

import numpy as np
import pytest

from tests.recorded_runs import CASES, RECORDINGS, REWARD_MODEL_CASES, _reward_model_case, machine_fingerprint

#: The recording made on this machine (``None``: none was)
RECORDED = next(
    (data for data in (np.load(path) for path in RECORDINGS) if str(data["fingerprint"]) == machine_fingerprint()), None
)


def assert_matches_recording(name: str, outcome: dict[str, np.ndarray]) -> None:
    assert RECORDED is not None
    recorded = {key.split("/", 1)[1]: RECORDED[key] for key in RECORDED.files if key.startswith(f"{name}/")}
    assert set(outcome) == set(recorded), name
    for key, value in outcome.items():
        assert np.array_equal(value, recorded[key]), f"{name}: {key} differs from the recording"


def skip_unless_recording_machine(name: str | None = None) -> None:
    if RECORDED is None:
        pytest.skip(
            "no recording was made on this processor or numpy/torch build, whose float32 rounding differs; "
            "record one here with `python -m tests.recorded_runs --out tests/data/recorded_runs_<commit>.npz` on the "
            "commit before a change"
        )
    if name is not None and not any(key.startswith(f"{name}/") for key in RECORDED.files):
        pytest.skip(f"the recording made on this machine has no case {name!r} (it is older than the case)")


@pytest.mark.parametrize("name", sorted(CASES))
def test_in_process_run_is_as_recorded(name):
    skip_unless_recording_machine(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # the 0.3.0 spelling throughout
        outcome = CASES[name]()
    assert_matches_recording(name, outcome)


@pytest.mark.parametrize("name", sorted(REWARD_MODEL_CASES))
def test_020_spelling_is_as_recorded(name):
    """The reward models' 0.2.0 spelling still runs as it did, with a DeprecationWarning that shows the new one."""
    skip_unless_recording_machine(name)
    with pytest.warns(DeprecationWarning, match="0.2.0 spelling of the reward model.*write reward_model="):
        outcome = _reward_model_case(name, spelling_020=True)
    assert_matches_recording(name, outcome)
