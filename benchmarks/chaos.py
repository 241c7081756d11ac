"""
Reliability under faults, measured: a killed learner resumed from its checkpoints, and a chaos soak on a simulated
two-node Ray cluster. Results: ``benchmarks/results/chaos.md``.

**A killed learner** (``learner``): a training subprocess with SB3's ``CheckpointCallback`` gets SIGKILL at a random
moment (after a random delay once its newest checkpoint appeared), ``--kills`` times; each time a new subprocess
resumes from the newest checkpoint with ``load`` and ``learn(reset_num_timesteps=False)``, until ``--iterations``
iterations are done. Then an uninterrupted subprocess trains the same seed, and the two final models must be equal
bit for bit (search distribution, generator, policy buffers, iteration count)::

    python -m benchmarks.chaos learner --kills 20 --iterations 100 --config paper              # in process
    python -m benchmarks.chaos learner --kills 20 --iterations 30 --config small --ray          # on Ray workers

**The chaos soak** (``soak``): ``ray.cluster_utils.Cluster`` with two nodes on this machine (loopback only), a
:class:`~sb3_vbppe.distributed.RayEvaluator` with a worker on each node, and VBPPE training for ``--minutes``. A
chaos thread kills a random worker every 10-30 s, alternating ``ray.kill`` (restartable) and SIGKILL of the worker's
process, and removes the non-head node once, halfway. Every iteration's search state is hashed (SHA-256 of the search
distribution's and the generator's tensors). Beside it, in its own process, runs the undisturbed run of the same seed:
the workers' own code without Ray (:class:`LocalWorker`; per-job seeds make it the Ray run for any layout), paced so
that it never runs ahead of the soak and stops at the soak's last iteration. Its hashes must equal the soak's,
iteration by iteration, the last one included (the final distribution, bit for bit)::

    python -m benchmarks.chaos soak --minutes 3     # a check
    python -m benchmarks.chaos soak --minutes 30 --output runs/chaos

It reports iterations, kills and restarts survived, the node loss, the learner's RSS and Ray's object-store use at
the start and the end, and the wall time lost to faults (the iterations' time beyond the undisturbed run's median).
Set ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` is done here before Ray starts. Linux only (``/proc``).

``report <folder>`` prints the markdown tables of the summaries in a results folder (``benchmarks/results/chaos``).
``child`` is the training subprocess of ``learner`` (not for direct use).
"""

from __future__ import annotations

import os

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only, before Ray is imported

import argparse
import faulthandler
import hashlib
import json
import logging
import platform
import random
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

from sb3_vbppe import VBPPE, IterationCallback
from sb3_vbppe.common.base import ParameterExplorationAlgorithm
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.rollout import Evaluator, PopulationRequest, PopulationResult, RolloutSink

ROOT = Path(__file__).resolve().parents[1]
#: ``learn``'s budget when the iteration count decides (:class:`StopAfter`).
NO_STEP_LIMIT = 10**15
#: The configurations: ``small`` (the test suite's SMALL model, J = K = 4) and ``paper`` (VBPPE's defaults, J = K = 26).
CONFIGS: dict[str, dict[str, Any]] = {
    "small": dict(population_size=4, n_eval_episodes=4, ensemble_size=3, policy_kwargs=dict(net_arch=[8])),
    "paper": {},
}
#: VecEnv steps between checkpoints in process (4 per iteration: 200 VecEnv steps of ``J * K`` envs); on Ray,
#: every chunk result (``chunks_per_worker=2``: 4 per iteration on 2 workers).
CHECKPOINT_FREQ = {"in_process": 50, "ray": 1}


def n_envs(config: str) -> int:
    """Envs of the in-process vectorised Pendulum: ``J * K`` (one episode per env per iteration)."""
    kwargs = CONFIGS[config]
    return int(kwargs.get("population_size", 26)) * int(kwargs.get("n_eval_episodes", 26))


def search_state(model: ParameterExplorationAlgorithm) -> dict[str, th.Tensor]:
    """The search state compared bit for bit: distribution, generator (saved), policy buffers."""
    state = {f"search_distribution.{k}": v for k, v in model.search_distribution.state_dict().items()}
    state["rng.state"] = model.rng.state
    state |= {f"policy.{k}": v for k, v in model.policy.state_dict().items()}
    return state


def state_hash(model: ParameterExplorationAlgorithm) -> str:
    """SHA-256 of the search distribution's and the generator's tensors (bytes, in key order)."""
    digest = hashlib.sha256()
    tensors = {f"search_distribution.{k}": v for k, v in model.search_distribution.state_dict().items()}
    tensors["rng.state"] = model.rng.state
    for key in sorted(tensors):
        digest.update(key.encode())
        digest.update(tensors[key].detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def same_state(a: ParameterExplorationAlgorithm, b: ParameterExplorationAlgorithm) -> list[str]:
    """The names of the search-state tensors that differ (empty: bit for bit the same), and the iteration count."""
    sa, sb = search_state(a), search_state(b)
    differ = [k for k in sorted(set(sa) | set(sb)) if k not in sa or k not in sb or not th.equal(sa[k], sb[k])]
    if a.n_iterations != b.n_iterations:
        differ.append(f"n_iterations {a.n_iterations} != {b.n_iterations}")
    return differ


class StopAfter(IterationCallback):
    """Stop training once the model has completed ``iterations`` iterations."""

    def __init__(self, iterations: int) -> None:
        super().__init__()
        self.iterations = iterations

    def _on_iteration_end(self) -> bool:
        return self.model.n_iterations < self.iterations  # type: ignore[attr-defined]


# --- a killed learner -----------------------------------------------------------------------------------------------


def checkpoint_steps(path: Path) -> int:
    """The step count in a ``CheckpointCallback`` file name (``ckpt_<steps>_steps.zip``)."""
    match = re.fullmatch(r"ckpt_(\d+)_steps\.zip", path.name)
    return int(match.group(1)) if match else -1


def newest_checkpoint(folder: Path) -> Path | None:
    """The checkpoint with the most steps in ``folder`` (``None`` if there is none)."""
    files = [p for p in folder.glob("ckpt_*_steps.zip") if checkpoint_steps(p) >= 0]
    return max(files, key=checkpoint_steps) if files else None


def child(folder: Path, iterations: int, config: str, seed: int, ray_address: str | None) -> None:
    """
    The training subprocess: resume from the newest checkpoint in ``folder`` (or start), train with checkpoints
    until ``iterations`` iterations are done, save ``final.zip``.
    """
    th.set_num_threads(1)
    folder.mkdir(parents=True, exist_ok=True)
    kwargs: dict[str, Any] = {}
    env: Any
    if ray_address is not None:
        import ray

        from sb3_vbppe.distributed import RayEvaluator

        ray.init(address=ray_address, log_to_driver=False, logging_level=logging.ERROR)
        vectorized = config == "paper"
        evaluator = RayEvaluator(
            "Pendulum-v1",
            num_workers=2,
            envs_per_worker=n_envs(config) // 4 if vectorized else 2,
            vectorized=vectorized,
            chunks_per_worker=2,
        )
        kwargs["evaluator"] = evaluator
        env = "Pendulum-v1"
        freq = CHECKPOINT_FREQ["ray"]
    else:
        env = make_vec_pendulum(n_envs(config), seed=seed)
        freq = CHECKPOINT_FREQ["in_process"]
    checkpoints = CheckpointCallback(save_freq=freq, save_path=str(folder), name_prefix="ckpt")
    callback = CallbackList([checkpoints, StopAfter(iterations)])
    newest = newest_checkpoint(folder)
    if newest is None:
        model = VBPPE("MlpPolicy", env, seed=seed, **CONFIGS[config], **kwargs)
        resumed = False
    else:
        model = VBPPE.load(newest, env=None if ray_address else env, **kwargs)
        resumed = True
    print(f"child {os.getpid()}: {'resumed from ' + newest.name if newest else 'started'}", flush=True)
    if model.n_iterations < iterations:
        model.learn(NO_STEP_LIMIT, callback=callback, log_interval=None, reset_num_timesteps=not resumed)
    model.save(folder / "final.zip")
    print(f"child {os.getpid()}: done, {model.n_iterations} iterations, {model.num_timesteps} steps", flush=True)


def child_command(folder: Path, iterations: int, config: str, seed: int, ray_address: str | None) -> list[str]:
    command = [sys.executable, "-m", "benchmarks.chaos", "child", "--folder", str(folder), "--iterations", str(iterations)]
    command += ["--config", config, "--seed", str(seed)]
    return command + (["--ray-address", ray_address] if ray_address else [])


def child_env() -> dict[str, str]:
    """The subprocesses' environment: this checkout on the path, Ray on loopback."""
    env = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def kill_and_resume(
    folder: Path,
    kills: int,
    iterations: int,
    config: str = "small",
    seed: int = 0,
    ray_address: str | None = None,
    max_delay: float = 0.5,
    rng: random.Random | None = None,
    timeout: float = 600.0,
) -> dict[str, Any]:
    """
    Train in subprocesses, SIGKILLing each one ``max_delay * U(0, 1)`` seconds after a new checkpoint appeared, until
    ``kills`` kills are done; then let the last one finish. Returns the kills (each: seconds into the child, the
    newest checkpoint before it), the children started and the wall time.

    :raises RuntimeError: if a child fails, or does not finish within ``timeout`` seconds
    """
    rng = rng or random.Random(seed)
    folder.mkdir(parents=True, exist_ok=True)
    log = open(folder / "children.log", "a")  # noqa: SIM115 - kept open for all the children
    records: list[dict[str, Any]] = []
    children = 0
    start = time.time()
    try:
        while True:
            children += 1
            before = newest_checkpoint(folder)
            proc = subprocess.Popen(
                child_command(folder, iterations, config, seed, ray_address), cwd=ROOT, env=child_env(), stdout=log, stderr=log
            )
            born = time.time()
            if len(records) < kills:
                while proc.poll() is None and newest_checkpoint(folder) == before:
                    if time.time() - born > timeout:
                        proc.kill()
                        raise RuntimeError(f"child {children} wrote no checkpoint in {timeout} s (see {folder}/children.log)")
                    time.sleep(0.01)
                time.sleep(rng.uniform(0.0, max_delay))
                if proc.poll() is None:
                    proc.send_signal(signal.SIGKILL)
                    proc.wait()
                    records.append(dict(after_s=round(time.time() - born, 2), newest=str(newest_checkpoint(folder))))
                    continue
            proc.wait(timeout=timeout)
            if proc.returncode != 0:
                raise RuntimeError(f"child {children} failed with code {proc.returncode} (see {folder}/children.log)")
            break
    finally:
        log.close()
    return dict(kills=records, children=children, seconds=time.time() - start)


def run_learner(args: argparse.Namespace) -> None:
    """``learner``: kills and resumptions, then an uninterrupted run; compare the two final models."""
    address = None
    if args.ray:
        import ray

        ray.init(num_cpus=4, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
        address = ray.get_runtime_context().gcs_address
    where = "ray" if args.ray else "in_process"
    base = args.output / f"learner_{where}_{args.config}_seed{args.seed}"
    killed, straight = base / "killed", base / "uninterrupted"
    for folder in (killed, straight):
        if folder.exists():
            for file in folder.iterdir():
                file.unlink()
    print(machine(), flush=True)
    report = kill_and_resume(killed, args.kills, args.iterations, args.config, args.seed, address, args.max_delay)
    print(f"{len(report['kills'])} kills, {report['children']} children, {report['seconds']:.0f} s", flush=True)
    begin = time.time()
    kill_and_resume(straight, 0, args.iterations, args.config, args.seed, address)
    straight_seconds = time.time() - begin
    a, b = VBPPE.load(killed / "final.zip"), VBPPE.load(straight / "final.zip")
    differ = same_state(a, b)
    left = sorted(p.name for p in killed.iterdir() if p.name.endswith(".tmp"))
    summary = dict(
        mode=where,
        config=args.config,
        seed=args.seed,
        iterations=args.iterations,
        kills=len(report["kills"]),
        children=report["children"],
        kill_times_s=[k["after_s"] for k in report["kills"]],
        killed_seconds=round(report["seconds"], 1),
        uninterrupted_seconds=round(straight_seconds, 1),
        killed_num_timesteps=a.num_timesteps,
        uninterrupted_num_timesteps=b.num_timesteps,
        torn_saves_left=len(left),
        bit_for_bit=not differ,
        differ=differ,
    )
    (base / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary), flush=True)
    if differ:
        raise SystemExit(f"the resumed run differs from the uninterrupted one: {differ}")


# --- the chaos soak on a two-node cluster ---------------------------------------------------------------------------


def machine() -> str:
    return (
        f"{platform.machine()} {os.cpu_count()} CPUs, {platform.platform()}, Python {platform.python_version()}, "
        f"torch {th.__version__}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )


def rss_mib(pid: int | str = "self") -> float:
    """Resident memory of a process in MiB (``/proc/<pid>/statm``)."""
    with open(f"/proc/{pid}/statm") as file:
        return int(file.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def worker_pids(parents: set[int] | None = None) -> list[int]:
    """
    PIDs of this machine's Ray ``RolloutWorker`` actor processes (their process title is ``ray::RolloutWorker...``);
    with ``parents``, only those started by these processes (the raylets of one cluster).
    """
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as file:
                command = file.read().split(b"\0")[0]
            if not command.startswith(b"ray::RolloutWorker"):
                continue
            if parents is not None:
                with open(f"/proc/{entry}/status") as file:
                    ppid = int(next(line for line in file if line.startswith("PPid:")).split()[1])
                if ppid not in parents:
                    continue
        except (OSError, StopIteration, ValueError):
            continue
        pids.append(int(entry))
    return sorted(pids)


def raylet_pids(cluster: Any) -> set[int]:
    """The raylet processes of a ``ray.cluster_utils.Cluster``'s live nodes."""
    from ray._private import ray_constants

    pids = set()
    for node in [cluster.head_node, *cluster.worker_nodes]:
        for info in node.all_processes.get(ray_constants.PROCESS_TYPE_RAYLET, []):
            pids.add(int(info.process.pid))
    return pids


class LocalWorker(Evaluator):
    """
    The undisturbed reference without Ray: one :class:`~sb3_vbppe.distributed.ray_evaluator.RolloutWorker` (the Ray
    actor's own class) in this process runs all the jobs, seeded per job as on Ray, so its runs are the Ray runs,
    bit for bit, for any layout of workers (the property RayEvaluator documents and tests/test_distributed.py tests).
    """

    def __init__(self, env: str, envs_per_worker: int, vectorized: bool) -> None:
        from sb3_vbppe.distributed.ray_evaluator import RolloutWorker

        self.worker = RolloutWorker(env, envs_per_worker, vectorized)

    def evaluate(self, request: PopulationRequest, sink: RolloutSink) -> PopulationResult | None:
        policy = request.policy
        n_episodes = request.n_episodes
        jobs = np.arange(request.n_jobs)
        table = np.asarray(request.candidates, dtype=np.float32)
        result = self.worker.run(
            type(policy), policy._get_constructor_parameters(), table, jobs, n_episodes, request.job_seeds()
        )
        dones = np.ones(len(result.infos), dtype=bool)
        keep_going = sink.on_steps(result.n_steps, {"dones": dones, "infos": result.infos, "n_steps": result.n_steps})
        sink.on_episodes(result.infos, dones)
        if not keep_going:
            return None
        returns = np.zeros((request.n_candidates, n_episodes))
        lengths = np.zeros((request.n_candidates, n_episodes), dtype=np.int64)
        candidate, episode = np.divmod(result.jobs, n_episodes)
        returns[candidate, episode] = result.returns
        lengths[candidate, episode] = result.lengths
        return PopulationResult(returns=returns, lengths=lengths)


def object_store_mib() -> float:
    """Ray's object-store memory in use, MiB (the cluster's ``object_store_memory`` resource less what is available)."""
    import ray

    total = float(ray.cluster_resources().get("object_store_memory", 0.0))
    free = float(ray.available_resources().get("object_store_memory", total))
    return (total - free) / 2**20


def plasma_used_mib() -> float | None:
    """Ray's own memory summary of the plasma store in use, MiB (``None`` if this Ray cannot say)."""
    try:
        from ray._private.internal_api import memory_summary

        text = memory_summary(stats_only=True)
    except Exception:
        return None
    match = re.search(r"Plasma memory usage (\d+(?:\.\d+)?) MiB", text)
    return float(match.group(1)) if match else None


class Hashes(IterationCallback):
    """Record each iteration's :func:`state_hash` and wall time."""

    def __init__(
        self, stop_at: float | None = None, iterations: int | None = None, label: str = "", file: Path | None = None
    ) -> None:
        super().__init__()
        self.label = label
        self.file = None if file is None else open(file, "w")  # noqa: SIM115 - one line per iteration, closed by close()
        self.hashes: list[str] = []
        self.seconds: list[float] = []
        self.stop_at, self.iterations = stop_at, iterations
        self.last = time.perf_counter()

    def _on_iteration_end(self) -> bool:
        now = time.perf_counter()
        self.seconds.append(now - self.last)
        self.last = now
        self.hashes.append(state_hash(self.model))  # type: ignore[arg-type]
        if self.file is not None:
            self.file.write(self.hashes[-1] + "\n")
            self.file.flush()
        if len(self.hashes) % 200 == 0:
            print(f"{self.label}: iteration {len(self.hashes)}, {time.strftime('%H:%M:%S')}", flush=True)
        if self.iterations is not None and len(self.hashes) >= self.iterations:
            return False
        return self.stop_at is None or time.time() < self.stop_at

    def close(self) -> None:
        if self.file is not None:
            self.file.close()


#: Bytes per line of a hash file (64 hex digits and a newline).
HASH_LINE = 65


class Paced(Hashes):
    """
    The undisturbed reference's callback, in its own process beside the soak: never more iterations than the soak
    has done (its hash file's lines), and stop at the soak's final count (its ``done`` file).
    """

    def __init__(self, soak_hashes: Path, done: Path, file: Path, limit_s: float) -> None:
        super().__init__(label="undisturbed", file=file)
        self.soak_hashes, self.done, self.deadline = soak_hashes, done, time.time() + limit_s
        self.waited = 0.0

    def _on_iteration_end(self) -> bool:
        super()._on_iteration_end()
        n = len(self.hashes)
        while time.time() < self.deadline:
            if self.done.exists():
                return n < int(self.done.read_text())
            if self.soak_hashes.exists() and self.soak_hashes.stat().st_size // HASH_LINE > n:
                return True
            time.sleep(0.05)
            self.waited += 0.05
        return False


def run_reference(args: argparse.Namespace) -> None:
    """``reference``: the soak's undisturbed run, paced by the soak (see :class:`Paced`)."""
    th.set_num_threads(1)
    layout = SOAK_LAYOUT
    model = soak_model(LocalWorker("Pendulum-v1", int(layout["envs_per_worker"]), bool(layout["vectorized"])), args.seed)
    paced = Paced(
        args.folder / "soak_hashes.txt", args.folder / "soak_done", args.folder / "reference_hashes.txt", args.limit_s
    )
    start = time.time()
    model.learn(NO_STEP_LIMIT, callback=paced, log_interval=None)
    paced.close()
    (args.folder / "reference_summary.json").write_text(
        json.dumps(
            dict(
                iterations=model.n_iterations,
                wall_s=round(time.time() - start, 1),
                waited_s=round(paced.waited, 1),
                median_iteration_s=round(statistics.median(paced.seconds), 4) if paced.seconds else None,
            )
        )
    )


class Chaos(threading.Thread):
    """Kill a random worker every ``U(low, high)`` seconds, alternating ``ray.kill`` and SIGKILL; remove a node once."""

    def __init__(self, evaluator: Any, cluster: Any, node: Any, remove_at: float, end: float, rng: random.Random) -> None:
        super().__init__(daemon=True)
        self.evaluator, self.cluster, self.node = evaluator, cluster, node
        self.remove_at, self.end, self.rng = remove_at, end, rng
        self.events: list[dict[str, Any]] = []
        self.halt = threading.Event()

    def log(self, what: str, **extra: Any) -> None:
        self.events.append(dict(t=time.time(), what=what, **extra))
        print(f"chaos: {what} {extra or ''} at {time.strftime('%H:%M:%S')}", flush=True)

    def run(self) -> None:
        import ray

        n = 0
        while not self.halt.is_set():
            wait = self.rng.uniform(10.0, 30.0)
            if self.node is not None and time.time() + wait > self.remove_at:
                self.halt.wait(max(0.0, self.remove_at - time.time()))
                if self.halt.is_set():
                    break
                self.cluster.remove_node(self.node, allow_graceful=False)
                self.log("remove_node")
                self.node = None
                continue
            if self.halt.wait(wait) or time.time() > self.end:
                break
            n += 1
            try:
                if n % 2:
                    worker = self.rng.choice(self.evaluator.workers)
                    ray.kill(worker, no_restart=False)
                    self.log("ray.kill")
                else:
                    pids = worker_pids(raylet_pids(self.cluster))
                    if not pids:
                        self.log("no worker process found")
                        continue
                    pid = self.rng.choice(pids)
                    os.kill(pid, signal.SIGKILL)
                    self.log("os.kill", pid=pid)
            except Exception as error:  # a worker mid-restart: say so, go on
                self.log(f"kill failed: {error!r}")


def soak_model(evaluator: Any, seed: int) -> VBPPE:
    """The soak's model: VBPPE, MLP [16], J = 8 candidates of K = 8 episodes of Pendulum (12,800 steps an iteration)."""
    return VBPPE(
        "MlpPolicy",
        "Pendulum-v1",
        population_size=8,
        n_eval_episodes=8,
        policy_kwargs=dict(net_arch=[16]),
        seed=seed,
        evaluator=evaluator,
    )


SOAK_LAYOUT: dict[str, Any] = dict(num_workers=2, envs_per_worker=8, vectorized=True, chunks_per_worker=2)


def run_soak(args: argparse.Namespace) -> None:
    import ray
    from ray.cluster_utils import Cluster

    from sb3_vbppe.distributed import RayEvaluator

    th.set_num_threads(1)
    args.output.mkdir(parents=True, exist_ok=True)
    print(machine(), flush=True)
    # Ray records the newest cluster in a file that a plain ray.init() elsewhere on this machine would then join; put
    # back what was there, so that other Ray users of the machine do not land on the soak's cluster.
    current = Path(tempfile.gettempdir()) / "ray" / "ray_current_cluster"
    before = current.read_text() if current.exists() else None
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 2, "include_dashboard": False})
    second = cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, log_to_driver=False, logging_level=logging.ERROR)
    if before is None:
        current.unlink(missing_ok=True)
    else:
        current.write_text(before)
    layout: dict[str, Any] = dict(SOAK_LAYOUT, max_restarts=100_000, max_task_retries=100_000, timeout=300.0)
    evaluator = RayEvaluator("Pendulum-v1", **layout)
    nodes = ray.get([w.node_id.remote() for w in evaluator.workers])
    print(f"workers on {len(set(nodes))} nodes", flush=True)
    model = soak_model(evaluator, args.seed)
    for stale in ("soak_hashes.txt", "soak_done", "reference_hashes.txt", "reference_summary.json"):
        (args.output / stale).unlink(missing_ok=True)
    # The undisturbed run of the same seed, beside the soak in its own process (paced by the soak's progress, so it
    # ends with it): the workers' code without Ray.
    reference_log = open(args.output / "reference.log", "w")  # noqa: SIM115 - closed after the reference ends
    reference = subprocess.Popen(
        [
            *(sys.executable, "-m", "benchmarks.chaos", "reference", "--folder", str(args.output)),
            *("--seed", str(args.seed), "--limit-s", str(60.0 * args.minutes * 3 + 600)),
        ],
        cwd=ROOT,
        env=child_env(),
        stdout=reference_log,
        stderr=reference_log,
    )
    start = time.time()
    end = start + 60.0 * args.minutes
    hashes = Hashes(stop_at=end, label="soak", file=args.output / "soak_hashes.txt")
    at_start = dict(rss_mib=round(rss_mib(), 1), object_store_mib=round(object_store_mib(), 2), plasma_mib=plasma_used_mib())
    chaos = Chaos(evaluator, cluster, second, start + (end - start) / 2, end, random.Random(args.seed))
    chaos.start()
    error = None
    try:
        model.learn(NO_STEP_LIMIT, callback=hashes, log_interval=None)
    except Exception as caught:  # reported, not hidden
        error = repr(caught)
    chaos.halt.set()
    chaos.join()
    wall = time.time() - start
    at_end = dict(rss_mib=round(rss_mib(), 1), object_store_mib=round(object_store_mib(), 2), plasma_mib=plasma_used_mib())
    alive = len(evaluator._alive)
    try:
        nodes_at_end = len(set(ray.get([w.node_id.remote() for w in evaluator.workers], timeout=120)))
    except Exception:  # reported as unknown
        nodes_at_end = -1
    model.save(args.output / "soak_final.zip")
    print(f"soak: {model.n_iterations} iterations in {wall:.0f} s; shutting the cluster down", flush=True)
    evaluator.close()
    ray.shutdown()
    cluster.shutdown()
    print(f"soak: {model.n_iterations} iterations in {wall:.0f} s, {len(chaos.events)} events, error={error}", flush=True)

    hashes.close()
    (args.output / "soak_done").write_text(str(model.n_iterations))
    reference.wait(timeout=60.0 * args.minutes * 3 + 900)
    reference_log.close()
    reference_hashes = [line.strip() for line in (args.output / "reference_hashes.txt").read_text().splitlines()]
    reference_summary = json.loads((args.output / "reference_summary.json").read_text())
    first_difference = next(
        (i + 1 for i, (a, b) in enumerate(zip(hashes.hashes, reference_hashes, strict=False)) if a != b), None
    )
    final_same = (
        len(reference_hashes) == model.n_iterations and bool(hashes.hashes) and reference_hashes[-1] == hashes.hashes[-1]
    )
    # Time lost to faults: each soak iteration's time beyond the soak's own median iteration (most iterations see no
    # fault; the undisturbed run's median is reported beside it, but ran later, under other load on a shared machine).
    median = statistics.median(hashes.seconds) if hashes.seconds else 0.0
    lost = sum(max(0.0, s - median) for s in hashes.seconds)
    kinds = [e["what"] for e in chaos.events]
    summary = dict(
        minutes=args.minutes,
        seed=args.seed,
        machine=machine(),
        iterations=model.n_iterations,
        num_timesteps=model.num_timesteps,
        error=error,
        ray_kills=kinds.count("ray.kill"),
        os_kills=kinds.count("os.kill"),
        node_removed=kinds.count("remove_node"),
        other_events=[k for k in kinds if k not in ("ray.kill", "os.kill", "remove_node")],
        workers_alive_at_end=alive,
        worker_nodes_at_start=len(set(nodes)),
        worker_nodes_at_end=nodes_at_end,
        soak_wall_s=round(wall, 1),
        reference_iterations=reference_summary["iterations"],
        reference_wall_s=reference_summary["wall_s"],
        reference_waited_for_the_soak_s=reference_summary["waited_s"],
        reference_median_iteration_s=reference_summary["median_iteration_s"],
        soak_median_iteration_s=round(median, 4),
        iterations_over_1s=sum(s > 1.0 for s in hashes.seconds),
        slowest_iteration_s=round(max(hashes.seconds), 2) if hashes.seconds else None,
        wall_lost_to_faults_s=round(lost, 1),
        at_start=at_start,
        at_end=at_end,
        hashes_compared=min(len(hashes.hashes), len(reference_hashes)),
        first_differing_iteration=first_difference,
        final_bit_for_bit=final_same,
        events=[dict(e, t=round(e["t"] - start, 1)) for e in chaos.events],
    )
    (args.output / f"soak_{args.minutes:g}min_seed{args.seed}.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps({k: v for k, v in summary.items() if k != "events"}), flush=True)
    if not final_same or first_difference is not None or error is not None:
        raise SystemExit("the soak lost something: see the summary")


def report(folder: Path) -> str:
    """Markdown tables of the summaries in ``folder``: ``learner_*.json``, ``soak_*.json``, ``flatness_*.csv``."""
    import csv

    lines: list[str] = []
    learners = [json.loads(p.read_text()) for p in sorted(folder.glob("learner_*.json"))]
    if learners:
        lines += [
            "| run | config | iterations | kills | children | bit for bit | wall, killed (s) | wall, uninterrupted (s) "
            "| steps, killed | steps, uninterrupted | torn saves left |",
            "|---|---|---:|---:|---:|---|---:|---:|---:|---:|---:|",
        ]
        for r in learners:
            lines.append(
                f"| {r['mode']} | {r['config']} | {r['iterations']} | {r['kills']} | {r['children']} | "
                f"{'yes' if r['bit_for_bit'] else 'NO: ' + ', '.join(r['differ'])} | {r['killed_seconds']} | "
                f"{r['uninterrupted_seconds']} | {r['killed_num_timesteps']:,} | {r['uninterrupted_num_timesteps']:,} | "
                f"{r['torn_saves_left']} |"
            )
        lines.append("")
    for path in sorted(folder.glob("soak_*.json")):
        r = json.loads(path.read_text())
        rows = [
            ("minutes (flag)", r["minutes"]),
            ("machine, date", r["machine"]),
            ("iterations", r["iterations"]),
            ("environment steps", f"{r['num_timesteps']:,}"),
            ("`ray.kill` of a worker survived", r["ray_kills"]),
            ("SIGKILL of a worker process survived", r["os_kills"]),
            ("node removed (survived)", r["node_removed"]),
            ("other chaos events", ", ".join(r["other_events"]) or "none"),
            ("error", r["error"] or "none"),
            ("workers alive at the end", r["workers_alive_at_end"]),
            ("nodes with workers, start / end", f"{r['worker_nodes_at_start']} / {r['worker_nodes_at_end']}"),
            ("iterations compared with the undisturbed run (hash of each)", r["hashes_compared"]),
            ("first differing iteration", r["first_differing_iteration"] or "none"),
            ("final distribution bit for bit", "yes" if r["final_bit_for_bit"] else "NO: " + ", ".join(r["differ"])),
            ("soak wall time (s)", r["soak_wall_s"]),
            ("median iteration, soak (s)", r["soak_median_iteration_s"]),
            (
                "median time between iterations, undisturbed reference (s, its waits for the soak included)",
                r["reference_median_iteration_s"],
            ),
            (
                "undisturbed reference: iterations, wall (s), of which waiting for the soak (s)",
                f"{r.get('reference_iterations')}, {r['reference_wall_s']}, {r.get('reference_waited_for_the_soak_s')}",
            ),
            ("iterations over 1 s", r["iterations_over_1s"]),
            ("slowest iteration (s)", r["slowest_iteration_s"]),
            ("wall time lost to faults (s): sum of iteration time beyond the soak's median", r["wall_lost_to_faults_s"]),
            ("learner RSS, start / end (MiB)", f"{r['at_start']['rss_mib']} / {r['at_end']['rss_mib']}"),
            (
                "object store in use, start / end (MiB)",
                f"{r['at_start']['object_store_mib']} / {r['at_end']['object_store_mib']} "
                f"(plasma: {r['at_start']['plasma_mib']} / {r['at_end']['plasma_mib']})",
            ),
        ]
        lines += [f"`{path.name}`:", "", "| measure | value |", "|---|---|"]
        lines += [f"| {name} | {value} |" for name, value in rows]
        lines.append("")
    for path in sorted(folder.glob("flatness_*.csv")):
        with open(path) as file:
            table = list(csv.DictReader(file))
        by_iteration = {int(row["iteration"]): row for row in table}
        last = max(by_iteration)
        show = [i for i in (1, 1000, 2500, 5000, 7500, last) if i in by_iteration]
        keys = ["rss_mib", "objects", "ep_info_buffer", "logger_values", "reuse_buffer_elements", "obs_statistics_elements"]
        keys += ["policy_elements", "seconds"]
        lines += [f"`{path.name}`:", "", "| iteration | " + " | ".join(keys) + " |", "|---:|" + "---:|" * len(keys)]
        lines += [f"| {i} | " + " | ".join(by_iteration[i][k] for k in keys) + " |" for i in show]
        if 1000 in by_iteration and last > 1000:
            a, b = float(by_iteration[1000]["rss_mib"]), float(by_iteration[last]["rss_mib"])
            lines.append("")
            lines.append(f"RSS change from iteration 1000 to {last}: {100 * (b - a) / a:+.2f}% (target: within 5%)")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="mode", required=True)
    learner = sub.add_parser("learner", help="SIGKILL a training subprocess repeatedly, resume, compare")
    learner.add_argument("--kills", type=int, default=20)
    learner.add_argument("--iterations", type=int, default=100)
    learner.add_argument("--config", choices=sorted(CONFIGS), default="paper")
    learner.add_argument("--ray", action="store_true", help="train on a RayEvaluator (2 workers, a local Ray)")
    learner.add_argument("--max-delay", type=float, default=1.0, help="kill up to this many seconds after a checkpoint")
    learner.add_argument("--seed", type=int, default=0)
    learner.add_argument("--output", type=Path, default=Path("runs/chaos"))
    soak = sub.add_parser("soak", help="a chaos soak on a simulated two-node Ray cluster")
    soak.add_argument("--minutes", type=float, default=30.0)
    soak.add_argument("--seed", type=int, default=0)
    soak.add_argument("--output", type=Path, default=Path("runs/chaos"))
    ref = sub.add_parser("reference", help="the soak's undisturbed run (started by `soak`)")
    ref.add_argument("--folder", type=Path, required=True)
    ref.add_argument("--seed", type=int, default=0)
    ref.add_argument("--limit-s", type=float, default=7200.0)
    tables = sub.add_parser("report", help="print the markdown tables of a results folder's summaries")
    tables.add_argument("folder", type=Path)
    kid = sub.add_parser("child", help="the training subprocess of `learner`")
    kid.add_argument("--folder", type=Path, required=True)
    kid.add_argument("--iterations", type=int, required=True)
    kid.add_argument("--config", choices=sorted(CONFIGS), default="small")
    kid.add_argument("--seed", type=int, default=0)
    kid.add_argument("--ray-address", default=None)
    args = parser.parse_args()
    faulthandler.register(signal.SIGUSR1)  # kill -USR1 <pid> prints every thread's stack
    if args.mode == "child":
        child(args.folder, args.iterations, args.config, args.seed, args.ray_address)
    elif args.mode == "learner":
        run_learner(args)
    elif args.mode == "reference":
        run_reference(args)
    elif args.mode == "report":
        print(report(args.folder))
    else:
        run_soak(args)


if __name__ == "__main__":
    main()
