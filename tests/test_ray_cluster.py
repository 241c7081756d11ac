"""A two-node Ray cluster (simulated on this machine) trains to the same result as an evaluation without Ray."""

import os
import sys

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only (see docs/guide/ray.md)

import numpy as np
import pytest
import torch as th

from sb3_vbppe import VBPPE
from sb3_vbppe.rollout import Evaluator, PopulationResult, job_seeds, make_slots, run_jobs

ray = pytest.importorskip("ray")
cluster_utils = pytest.importorskip("ray.cluster_utils")

from sb3_vbppe.distributed import RayEvaluator  # noqa: E402
from tests._helpers import SMALL  # noqa: E402

ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


class SerialJobs(Evaluator):
    """The reference: the same per-job seeded episodes, one after the other in this process, no Ray."""

    def __init__(self, env_id):
        self.slots = make_slots(env_id, 1)

    def evaluate(self, request, sink):
        n_episodes, jobs = request.n_episodes, np.arange(request.n_jobs)
        seeds = job_seeds(request.env_seed, request.n_jobs)
        result = run_jobs(request.policy, self.slots, request.candidates, jobs, n_episodes, seeds)
        dones = np.ones(len(result.infos), dtype=bool)
        keep_going = sink.on_steps(result.n_steps, {"dones": dones, "infos": result.infos})
        sink.on_episodes(result.infos, dones)
        if not keep_going:
            return None
        return PopulationResult(result.returns.reshape(-1, n_episodes), result.lengths.reshape(-1, n_episodes))


def test_two_node_cluster_trains_like_one_process():
    reference = VBPPE("MlpPolicy", "CartPole-v1", evaluator=SerialJobs("CartPole-v1"), **SMALL).learn(3000, log_interval=None)

    cluster = cluster_utils.Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    try:
        ray.init(address=cluster.address, log_to_driver=False)
        with RayEvaluator("CartPole-v1", num_workers=2, envs_per_worker=2) as evaluator:
            nodes = set(ray.get([w.node_id.remote() for w in evaluator.workers]))
            assert len(nodes) == 2  # one worker per node (one CPU each)
            model = VBPPE("MlpPolicy", "CartPole-v1", evaluator=evaluator, **SMALL).learn(3000, log_interval=None)
    finally:
        ray.shutdown()
        cluster.shutdown()
    for key, value in reference.search_distribution.state_dict().items():
        assert th.equal(value, model.search_distribution.state_dict()[key]), key
    np.testing.assert_array_equal(reference.last_iteration.returns, model.last_iteration.returns)
    assert model.num_timesteps == reference.num_timesteps
