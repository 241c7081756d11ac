"""
A two-node Ray cluster (simulated on this machine, one instance for the module) trains to the same result as an
evaluation without Ray, also while its workers are killed again and again and a node leaves (the short version of
``python -m benchmarks.chaos soak``).
"""

import os
import signal
import sys

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only (see docs/guide/ray.md)

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_vbppe import VBPPE
from sb3_vbppe.rollout import Evaluator, PopulationResult, job_seeds, make_slots, run_jobs

ray = pytest.importorskip("ray")
cluster_utils = pytest.importorskip("ray.cluster_utils")

from benchmarks.chaos import same_state, worker_pids  # noqa: E402
from sb3_vbppe.distributed import RayEvaluator  # noqa: E402
from tests._helpers import ITER, SMALL  # noqa: E402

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


@pytest.fixture(scope="module")
def cluster():
    """Two nodes: the head (2 CPUs: room for a worker of the other node if that one leaves) and one of 1 CPU."""
    cluster = cluster_utils.Cluster(initialize_head=True, head_node_args={"num_cpus": 2})
    second = cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, log_to_driver=False)
    yield cluster, second
    ray.shutdown()
    cluster.shutdown()


def test_two_node_cluster_trains_like_one_process(cluster):
    reference = VBPPE("MlpPolicy", "CartPole-v1", evaluator=SerialJobs("CartPole-v1"), **SMALL).learn(3000, log_interval=None)
    with RayEvaluator("CartPole-v1", num_workers=2, envs_per_worker=2) as evaluator:
        nodes = set(ray.get([w.node_id.remote() for w in evaluator.workers]))
        assert len(nodes) == 2  # one worker per node
        model = VBPPE("MlpPolicy", "CartPole-v1", evaluator=evaluator, **SMALL).learn(3000, log_interval=None)
    for key, value in reference.search_distribution.state_dict().items():
        assert th.equal(value, model.search_distribution.state_dict()[key]), key
    np.testing.assert_array_equal(reference.last_iteration.returns, model.last_iteration.returns)
    assert model.num_timesteps == reference.num_timesteps


class Faults(BaseCallback):
    """At chosen worker results: ``ray.kill`` a worker (restartable), SIGKILL a worker's process, remove a node."""

    def __init__(self, evaluator, cluster, node):
        super().__init__()
        self.evaluator, self.cluster, self.node = evaluator, cluster, node
        self.done = []

    def _on_step(self):
        if self.n_calls in (2, 7):
            ray.kill(self.evaluator.workers[self.n_calls % 2], no_restart=False)
            self.done.append("ray.kill")
        elif self.n_calls in (4, 9):
            os.kill(worker_pids()[0], signal.SIGKILL)
            self.done.append("os.kill")
        elif self.n_calls == 6:
            self.cluster.remove_node(self.node, allow_graceful=False)
            self.done.append("remove_node")
        return True


@pytest.mark.slow  # five worker restarts: ~1 min on 2 idle cores, minutes on busy ones
def test_workers_killed_again_and_again_and_a_node_lost_change_nothing(cluster):
    """Run last in this module: it removes the second node."""
    reference = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=SerialJobs("Pendulum-v1"), **SMALL)
    reference.learn(6 * ITER, log_interval=None)
    with RayEvaluator("Pendulum-v1", num_workers=2, envs_per_worker=2, max_restarts=10, max_task_retries=10) as evaluator:
        faults = Faults(evaluator, *cluster)
        model = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=evaluator, **SMALL)
        model.learn(6 * ITER, callback=faults, log_interval=None)
        assert faults.done == ["ray.kill", "os.kill", "remove_node", "ray.kill", "os.kill"]
        assert len(set(ray.get([w.node_id.remote() for w in evaluator.workers]))) == 1  # both on the head now
    assert same_state(reference, model) == []
    np.testing.assert_array_equal(reference.last_iteration.returns, model.last_iteration.returns)
