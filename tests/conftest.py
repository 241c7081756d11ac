import os

import pytest
from hypothesis import settings

# Reproducible property-based tests in CI (a red CI must not depend on luck); set HYPOTHESIS_PROFILE=explore locally
# to search with fresh random examples.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("explore", deadline=None, max_examples=2000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def reference_run():
    """
    ``reference_run(algo, env="pendulums-4", iterations=3, **kwargs)``: the uninterrupted run that resumed runs are
    compared with, trained once per session and shared. Read it; do not train it on or change it.

    ``env``: ``"pendulums-4"`` (SB3's ``make_vec_env``, 4 Monitor-wrapped Pendulums, seed 0) or ``"vec-pendulum-16"``
    (the vectorised Pendulum, 16 envs, seed 0); ``kwargs`` override :data:`tests._helpers.SMALL`.
    """
    from sb3_vbppe.envs import make_vec_pendulum
    from tests._helpers import ITER, make, pendulums

    envs = {"pendulums-4": lambda: pendulums(4), "vec-pendulum-16": lambda: make_vec_pendulum(16, seed=0)}
    runs = {}

    def run(algo, env="pendulums-4", iterations=3, **kwargs):
        key = (algo.__name__, env, iterations, repr(sorted(kwargs.items())))
        if key not in runs:
            runs[key] = make(algo, envs[env](), **kwargs).learn(iterations * ITER, log_interval=None)
        return runs[key]

    return run
