"""
Every seed's run is bit for bit what it was when ``tests/data/recorded_runs.npz`` was recorded (at commit 139a05f,
before the rollout engine was merged into :mod:`sb3_vbppe.rollout`); the Ray cases are replayed in
``tests/test_distributed.py``. See :mod:`tests.recorded_runs` for the cases and for how to record them again.
"""

import numpy as np
import pytest

from tests.recorded_runs import CASES, DATA, machine_fingerprint

RECORDED = np.load(DATA)


def assert_matches_recording(name: str, outcome: dict[str, np.ndarray]) -> None:
    recorded = {key.split("/", 1)[1]: RECORDED[key] for key in RECORDED.files if key.startswith(f"{name}/")}
    assert set(outcome) == set(recorded), name
    for key, value in outcome.items():
        assert np.array_equal(value, recorded[key]), f"{name}: {key} differs from the recording"


def skip_unless_recording_machine() -> None:
    if str(RECORDED["fingerprint"]) != machine_fingerprint():
        pytest.skip(
            "the recording was made on another processor or numpy/torch build, whose float32 rounding differs; "
            "record it here with `python -m tests.recorded_runs` on the commit it names"
        )


@pytest.mark.parametrize("name", sorted(CASES))
def test_in_process_run_is_as_recorded(name):
    skip_unless_recording_machine()
    assert_matches_recording(name, CASES[name]())
