"""Where a run's batches come from: one in-process ``Collector``, or TorchRL's multi-process and Ray collectors.

:func:`make_collection` builds the collector of a ``marl_trl.train`` call for one of :data:`BACKENDS`:

- ``"single"``: a ``torchrl.collectors.Collector`` in the learner's process (the default);
- ``"multisync"``: a ``MultiSyncCollector``: ``num_workers`` processes, each stepping its own batched env of
  ``num_envs // num_workers`` rows, seeded ``seed + worker``; every batch holds every worker's share (concatenated
  along the env rows, so a batch has the shape a single collector's would), and the workers wait for the new
  weights before collecting the next one (no policy lag);
- ``"multiasync"``: a ``MultiAsyncCollector``: each batch is one worker's ``frames_per_batch`` frames, first ready
  first served, and the workers go on collecting while the learner updates. The policy lag (updates between the
  weights that collected a frame, as TorchRL's ``track_policy_version`` tags it, and the learner's) is logged as
  ``perf/policy_lag`` (mean) and ``perf/policy_lag_max``; a worker starts its next batch as soon as it delivers one
  and takes new weights between batches, so the lag stays within about ``2 * num_workers`` updates;
- ``"ray"``: a ``torchrl.collectors.distributed.RayCollector`` (synchronous, like ``"multisync"``) on a local Ray
  instance, or on the cluster at ``ray_address`` (``ray start --head``): ``pip install -e ".[ray]"``.

Every backend gets the policy's weights after each update (:meth:`Collection.sync`, TorchRL's
``update_policy_weights_``): parameters and buffers, so exploration schedules (``EGreedyModule``'s ``eps``) travel
too. Workers collect with a CPU copy of the policy; a learner on another ``device`` sends its weights once per
update and receives each batch in one copy. Frames are counted from the batches themselves.

>>> check_backend("multisync", num_workers=2, num_envs=64, frames_per_batch=1024)
2
>>> check_backend("threads", num_workers=2, num_envs=64, frames_per_batch=1024)
Traceback (most recent call last):
...
ValueError: collector must be one of ('single', 'multisync', 'multiasync', 'ray'), got 'threads'.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import os
import shutil
import tempfile
import traceback
from collections.abc import Callable, Iterator
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.data import Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.transforms import Transform

from ..compat import shared_mem_scheme
from ..environments import cap_episodes, make_env
from ..evaluation.episodes import RunningReturns
from ..nn.recurrent import recurrent_env, recurrent_modules
from .runfolder import write_text_atomic
from .settings import BACKENDS

__all__ = ["BACKENDS", "WORKER_KEY", "Collection", "WorkerEnv", "WorkerReturns", "WorkerStamp", "check_backend",
           "make_collection", "run_collection"]

#: the root entry a worker's env stamps on every step: which worker collected the row
WORKER_KEY = "worker"
#: the entry TorchRL's ``track_policy_version`` writes on every frame of an asynchronous collector
VERSION_KEY = "policy_version"


def check_backend(collector: str, num_workers: int | None, num_envs: int | None, frames_per_batch: int) -> int:
    """The number of workers of ``collector`` (1 for ``"single"``), or a ``ValueError`` saying what does not fit."""
    if collector not in BACKENDS:
        raise ValueError(f"collector must be one of {BACKENDS}, got {collector!r}.")
    if collector == "single":
        if num_workers not in (None, 1):
            raise ValueError(f"collector='single' runs one collector in the learner's process; num_workers="
                             f"{num_workers!r} needs collector='multisync', 'multiasync' or 'ray'.")
        return 1
    workers = 2 if num_workers is None else num_workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"num_workers must be an int >= 1, got {num_workers!r}.")
    if collector == "ray" and importlib.util.find_spec("ray") is None:
        raise ImportError("collector='ray' needs Ray, which is not installed: pip install -e \".[ray]\" (or "
                          "pip install 'ray>=2.60').")
    if num_envs is not None and num_envs % workers:
        raise ValueError(f"num_envs={num_envs} must split evenly over num_workers={workers} (each worker steps "
                         f"num_envs // num_workers env rows); use a multiple of {workers}.")
    if num_envs is not None and collector in ("multisync", "ray") and frames_per_batch % num_envs:
        raise ValueError(f"frames_per_batch={frames_per_batch} must be a multiple of num_envs={num_envs} with "
                         f"collector={collector!r}: every worker collects the same number of steps per batch.")
    return workers


class WorkerStamp(Transform):
    """Writes the worker's index under ``"worker"`` ``[*B]`` at every reset and step, so a batch from any backend
    says which worker (and so which env rows) each row came from.

    >>> env = TransformedEnv(make_env("two_step", num_envs=3), WorkerStamp(1))
    >>> env.rollout(2)["next", "worker"].tolist()
    [[1, 1], [1, 1], [1, 1]]
    """

    def __init__(self, worker: int) -> None:
        super().__init__(in_keys=[], out_keys=[WORKER_KEY])
        self.worker = int(worker)

    def _stamp(self, td: TensorDictBase) -> TensorDictBase:
        return td.set(WORKER_KEY, torch.full(td.batch_size, self.worker, dtype=torch.int64, device=td.device))

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._stamp(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._stamp(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        observation_spec[WORKER_KEY] = Unbounded(shape=observation_spec.shape, dtype=torch.int64,
                                                 device=observation_spec.device)
        return observation_spec


class WorkerReturns:
    """:class:`~marl_trl.evaluation.RunningReturns` per worker: a batch's rows are split by their ``"worker"`` stamp
    (an asynchronous batch holds one worker's rows, a synchronous one every worker's), so an episode that spans
    batches keeps adding to its own row. Without the stamp (``"single"``) the whole batch is one worker's."""

    def __init__(self, env: EnvBase) -> None:
        self.env = env
        self.trackers: dict[int, RunningReturns] = {}

    def update(self, batch: TensorDictBase) -> dict[str, list[float]]:
        stamp = batch.get(WORKER_KEY, None)
        if stamp is None:
            parts = {0: batch}
        else:
            rows = stamp.reshape(stamp.shape[0], -1)[:, 0]
            parts = {int(w): batch[rows == w] for w in rows.unique().tolist()}
        out: dict[str, list[float]] = {}
        for w, sub in parts.items():
            if w not in self.trackers:
                self.trackers[w] = RunningReturns(self.env, rows=sub.shape[0] if stamp is not None else None)
            for g, rets in self.trackers[w].update(sub).items():
                out.setdefault(g, []).extend(rets)
        return out


@dataclasses.dataclass
class WorkerEnv:
    """A picklable factory of one worker's collection env: the registered env ``name`` (``num_envs`` rows, seeded
    ``seed + worker``) or the user's zero-argument ``factory``, capped at ``max_episode_steps``, with the
    algorithm's ``env_transform``, the recurrent transforms of ``policy`` and a :class:`WorkerStamp`. Calling it
    (in the worker's process) also seeds that process's torch generator (exploration noise) with the same seed."""

    worker: int
    seed: int
    name: str | None = None
    env_kwargs: dict = dataclasses.field(default_factory=dict)
    num_envs: int = 1
    factory: Callable[[], EnvBase] | None = None
    max_episode_steps: int | None = None
    env_transform: Transform | None = None
    policy: Any = None
    error_dir: str | None = None

    def __call__(self) -> EnvBase:
        seed = self.seed + self.worker
        torch.manual_seed(seed)
        if self.name is not None:
            env = make_env(self.name, num_envs=self.num_envs, seed=seed, **self.env_kwargs)
        else:
            env = self.factory()
            if not isinstance(env, EnvBase):
                raise TypeError(f"env factory must return a TorchRL EnvBase, got {type(env).__name__}.")
            env.set_seed(seed)
        env = cap_episodes(env, self.max_episode_steps, warn=False)
        if self.env_transform is not None:
            env = TransformedEnv(env, self.env_transform.clone())
        if self.policy is not None:
            env = recurrent_env(env, self.policy)
        env = _ReportingEnv(env, WorkerStamp(self.worker))
        env.error_file = os.path.join(self.error_dir, f"worker{self.worker}.txt") if self.error_dir else None
        return env


class _ReportingEnv(TransformedEnv):
    """A worker's env that writes the error that kills it (type, message, traceback) where the learner reads it:
    TorchRL's process collectors only report that a worker exited."""

    error_file: str | None = None

    def _report(self, exc: BaseException) -> None:
        if self.error_file is not None:  # atomically: the learner never reads a half-written report
            write_text_atomic(self.error_file,
                              f"{type(exc).__name__}: {exc}\n\n" + "".join(traceback.format_exception(exc)))

    def _step(self, tensordict):
        try:
            return super()._step(tensordict)
        except BaseException as exc:
            self._report(exc)
            raise

    def _reset(self, tensordict=None, **kwargs):
        try:
            return super()._reset(tensordict, **kwargs)
        except BaseException as exc:
            self._report(exc)
            raise


class Collection:
    """The run's collector behind one interface: iterate for batches ``[rows, T]``, :meth:`sync` after every
    update, :meth:`lag` for a batch's policy lag, :meth:`shutdown` at the end."""

    def __init__(self, backend: str, collector, *, shared: bool, learner_device, started_ray: bool = False,
                 error_dir: str | None = None) -> None:
        self.backend = backend
        self.error_dir = error_dir
        self.collector = collector
        self.shared = shared  # the collector steps the learner's own policy object: nothing to send
        self.learner_device = torch.device(learner_device)
        self.version = 0
        self.started_ray = started_ray
        # TorchRL's Collector closes the env once total_frames are collected, and closing a batched env resets
        # torch's thread count to min(the initial pool, threads + workers): shutdown() puts the caller's back
        self.threads = torch.get_num_threads()

    def __iter__(self) -> Iterator[TensorDictBase]:
        try:
            for batch in self.collector:
                if self.backend == "ray" and batch.ndim == 3:  # [workers, rows, T] -> [rows, T]
                    batch = batch.flatten(0, 1)
                yield batch
                if self.worker_errors():  # a worker died while the learner used this batch
                    break
        except RuntimeError as exc:
            self._raise_worker_error(exc)
            raise
        self._raise_worker_error()

    def _raise_worker_error(self, cause: BaseException | None = None) -> None:
        """Raise the first worker's own error, if a worker wrote one."""
        errors = self.worker_errors()
        if errors:
            w, text = errors[0]
            raise RuntimeError(f"collector worker {w} ({self.backend}) failed with {text}") from cause

    def worker_errors(self) -> list[tuple[int, str]]:
        """``(worker, traceback)`` of every worker whose env raised, as the workers wrote them."""
        if self.error_dir is None or not os.path.isdir(self.error_dir):
            return []
        out = []
        for name in sorted(n for n in os.listdir(self.error_dir) if n.endswith(".txt")):  # not a .tmp in writing
            with open(os.path.join(self.error_dir, name)) as f:
                out.append((int(name[len("worker"):-len(".txt")]), f.read()))
        return out

    def sync(self, policy) -> None:
        """Send ``policy``'s parameters and buffers to every collecting copy (a no-op for a shared policy)."""
        self.version += 1
        if self.shared:
            return
        if self.worker_errors():
            # a dead worker never acknowledges weights: TorchRL's sender would wait WEIGHT_SYNC_TIMEOUT (60 s) for
            # it; nothing is sent, and the next batch raises the worker's own error (after this one's checkpoint)
            return
        weights = TensorDict.from_module(policy).data
        if self.learner_device.type != "cpu":
            weights = weights.to("cpu")
        self.collector.update_policy_weights_(weights)

    def lag(self, batch: TensorDictBase) -> dict[str, float]:
        """``{"perf/policy_lag": mean, "perf/policy_lag_max": max}`` over the batch's frames, where the collector
        tags frames with the policy version (asynchronous backends); else ``{}``."""
        versions = batch.get(VERSION_KEY, None)
        if versions is None:
            return {}
        lag = (self.version - versions.float()).clamp_min(0)
        return {"perf/policy_lag": float(lag.mean()), "perf/policy_lag_max": float(lag.max())}

    def shutdown(self) -> None:
        try:
            self.collector.shutdown(close_env=False) if self.backend == "single" else self.collector.shutdown()
        finally:
            torch.set_num_threads(self.threads)
            if self.error_dir is not None:
                shutil.rmtree(self.error_dir, ignore_errors=True)
            if self.started_ray:
                import ray

                ray.shutdown()


def make_collection(backend: str, env: EnvBase | None, worker_env: Callable[[int], WorkerEnv] | None, policy, *,
                    frames_per_batch: int, total_frames: int, num_workers: int, learner_device,
                    share_policy: bool = False, ray_address: str | None = None) -> Collection:
    """The :class:`Collection` of ``backend``.

    ``env`` is the learner's collection env (``"single"`` steps it); ``worker_env(w)`` gives worker ``w``'s env
    factory (the other backends). ``policy`` is the learner's exploration policy: with ``share_policy`` (only for
    ``"single"`` with a CPU learner) the collector steps it in place; everywhere else the collector gets a CPU copy
    that :meth:`Collection.sync` keeps current.
    """
    device = torch.device(learner_device)
    if backend == "single":
        shared = share_policy and device.type == "cpu"
        collect_policy = policy if shared else _cpu_copy(policy)
        collector = Collector(env, collect_policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                              device="cpu", storing_device="cpu", auto_register_policy_transforms=False)
        return Collection(backend, collector, shared=shared, learner_device=device)
    error_dir = tempfile.mkdtemp(prefix="marl_trl_workers_") if backend != "ray" else None
    factories = [dataclasses.replace(worker_env(w), error_dir=error_dir) for w in range(num_workers)]
    collect_policy = _cpu_copy(policy)
    common = dict(frames_per_batch=frames_per_batch, total_frames=total_frames)
    if backend in ("multisync", "multiasync"):
        cls = MultiSyncCollector if backend == "multisync" else MultiAsyncCollector
        # weights through shared memory, atomic where torchrl has it (marl_trl.compat); asynchronous: without waiting
        # for every worker's acknowledgement (a worker that died mid-batch would never send one; its death is
        # reported at the next batch)
        extra = {"cat_results": 0, "weight_sync_schemes": {"policy": shared_mem_scheme()}} if backend == "multisync" \
            else {"track_policy_version": True, "weight_sync_schemes": {"policy": shared_mem_scheme(sync=False)}}
        try:
            collector = cls(factories, collect_policy, device="cpu", storing_device="cpu",
                            num_threads=torch.get_num_threads(), auto_register_policy_transforms=False, **common,
                            **extra)
        except BaseException:  # no Collection owns the error folder yet
            shutil.rmtree(error_dir, ignore_errors=True)
            raise
        return Collection(backend, collector, shared=False, learner_device=device, error_dir=error_dir)
    started = _start_ray(ray_address)
    try:
        import ray
        from torchrl.collectors.distributed import RayCollector

        cpus = ray.cluster_resources().get("CPU", 1.0)
        collector = RayCollector(factories, collect_policy, num_collectors=num_workers, sync=True,
                                 collector_kwargs={"device": "cpu", "storing_device": "cpu",
                                                   "auto_register_policy_transforms": False},
                                 remote_configs={"num_cpus": min(1.0, cpus / num_workers)}, **common)
        collection = Collection(backend, collector, shared=False, learner_device=device, started_ray=started)
        collection.collector.update_policy_weights_(TensorDict.from_module(collect_policy).data)
        return collection
    except BaseException:
        if started:
            import ray

            ray.shutdown()
        raise


def run_collection(backend: str, run, train_env: EnvBase, *, total_frames: int, num_workers: int, num_envs: int,
                   env_factory, device, ray_address: str | None = None) -> Collection:
    """The collection of a ``marl_trl.train`` run (a :class:`~marl_trl.checkpoint.RunState`) up to
    ``total_frames``: ``"single"`` steps ``train_env``; every other backend builds one env per worker from the run's
    registered env (``num_envs // num_workers`` rows each) or from ``env_factory``, seeded ``seed + worker`` (plus
    the frames already collected, for a resumed run)."""
    parts, policy = run.parts, run.parts.exploration_policy
    collect_env = None  # only "single" steps the learner's env; the other backends build theirs in the workers
    if backend == "single":
        collect_env = TransformedEnv(train_env, parts.env_transform) if parts.env_transform is not None else train_env
        collect_env = recurrent_env(collect_env, policy)  # hidden states carried, reset at episode starts
    recurrent = bool(recurrent_modules(policy))

    def worker_env(w: int) -> WorkerEnv:
        # a resumed run's workers start from seed + frames so far: new episodes, not the run's first ones again
        return WorkerEnv(worker=w, seed=run.seed + run.frames, name=run.env_name, env_kwargs=run.env_kwargs,
                         num_envs=max(1, num_envs // num_workers), factory=None if run.env_name else env_factory,
                         max_episode_steps=run.max_episode_steps, env_transform=parts.env_transform,
                         policy=_cpu_copy(policy) if recurrent else None)

    return make_collection(backend, collect_env, worker_env, policy, frames_per_batch=run.config.frames_per_batch,
                           total_frames=total_frames - run.frames, num_workers=num_workers,
                           learner_device="cpu" if device is None else device, share_policy=device is None,
                           ray_address=ray_address)


def _cpu_copy(policy):
    return copy.deepcopy(policy).to("cpu")


def _start_ray(address: str | None) -> bool:
    """Connect to the Ray cluster at ``address``, or start a local one (no dashboard, loopback only); ``True`` when
    this call started it (and the run shuts it down at the end)."""
    import ray

    if ray.is_initialized():
        return False
    if address is not None:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                 _node_ip_address="127.0.0.1")
    return True
