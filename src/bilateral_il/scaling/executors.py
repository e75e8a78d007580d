"""Executors: run a list of independent jobs, locally or as Ray tasks, in job order.

A :class:`Job` is the JSON-like arguments ``args`` handed to a module-level function
``fn(args) -> result``, with the names of the arguments that are folders it reads
(``inputs``: a dataset, a checkpoint) and the folder it writes (``output``), so that a job
can run on a machine that does not share the driver's disk, and the CPUs it needs.

:class:`LocalExecutor` runs ``fn`` in spawned worker processes on this machine (the paths
are used as they are). :class:`RayExecutor` runs every job as a Ray task declaring
``job.num_cpus`` CPUs. Unless told that every node sees the driver's output
folder at the same path (``shared_fs=True``), the driver sends each input folder once
(``ray.put`` of its files' bytes; a node unpacks it into a cache under its temporary folder,
keyed by the folder's content hash), the task writes its output into a temporary folder on
its node and returns the files' bytes with its result, and the driver writes that folder
(atomically, :func:`bilateral_il.io.atomic_dir`). Either way ``on_done(index, result)`` is
called in the driver as each job finishes, so a killed driver keeps every finished job.
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import socket
import tempfile
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, as_completed, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from bilateral_il import progress
from bilateral_il.errors import UserError
from bilateral_il.io import atomic_dir, files_hash, folder_files
from bilateral_il.scaling.threads import share, worker_init

OnDone = Callable[[int, Any], None]


@dataclass(frozen=True)
class Job:
    """One unit of work for an executor: ``fn(job.args)``."""

    args: dict[str, Any]
    """The function's argument (JSON-like; paths as strings)."""
    inputs: tuple[str, ...] = ()
    """Keys of ``args`` holding folders the job reads (a dataset, a checkpoint)."""
    output: str | None = None
    """The key of ``args`` holding the folder the job writes."""
    num_cpus: int = 1
    """CPUs the job declares (Ray)."""

    def __post_init__(self) -> None:
        missing = [k for k in (*self.inputs, *([self.output] if self.output else [])) if k not in self.args]
        if missing:
            raise ValueError(f"Job names folders {missing} that are not among its args {sorted(self.args)}")


JobFn = Callable[[dict[str, Any]], Any]


@dataclass(frozen=True)
class Task:
    """A job of :meth:`Executor.stream`: ``fn(job.args)``, then ``then(result)`` in the driver,
    which may return more tasks (a training's run batches, submitted as it ends)."""

    fn: JobFn
    job: Job
    then: Callable[[Any], list[Task]] | None = None

    def done(self, result: Any) -> list[Task]:
        return list(self.then(result) or ()) if self.then else []


#: The environment Ray should see: no usage reporting (no network here), no import warning.
RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_DISABLE_IMPORT_WARNING": "1"}


class Executor(Protocol):
    """Runs jobs; ``name`` is recorded in the report's settings."""

    name: str

    def map(self, fn: JobFn, jobs: list[Job], desc: str, on_done: OnDone | None = None) -> list:
        """``[fn(job) for job in jobs]`` in job order; ``on_done(i, result)`` as each finishes."""
        ...

    def stream(self, tasks: list[Task], desc: str) -> None:
        """Run ``tasks`` and every task their ``then`` returns, submitted as each finishes and
        queued behind those already submitted, until none is left."""
        ...

    def close(self) -> None:
        """Release what the executor started."""
        ...


# --------------------------------------------------------------------------- local


class LocalExecutor:
    """``workers`` spawned processes on this machine (1 = in this process)."""

    name = "local"

    def __init__(self, workers: int = 1) -> None:
        self.workers = max(1, int(workers))

    def map(self, fn: JobFn, jobs: list[Job], desc: str, on_done: OnDone | None = None) -> list:
        results: list[Any] = [None] * len(jobs)
        if not jobs:
            return results
        with progress.bar(total=len(jobs), desc=desc, unit="job", leave=False) as bar:
            if self.workers <= 1 or len(jobs) == 1:
                for i, job in enumerate(jobs):
                    results[i] = fn(job.args)
                    if on_done:
                        on_done(i, results[i])
                    bar.update(1)
                return results
            ctx = multiprocessing.get_context("spawn")
            n = min(self.workers, len(jobs))
            # each worker takes its share of the cores as torch threads, so they do not fight
            with ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=worker_init,
                                     initargs=(share(n), os.getpid())) as pool:  # fmt: skip
                futures = {pool.submit(fn, job.args): i for i, job in enumerate(jobs)}
                try:
                    for fut in as_completed(futures):
                        i = futures[fut]
                        results[i] = fut.result()
                        if on_done:
                            on_done(i, results[i])
                        bar.update(1)
                except BaseException:
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
        return results

    def stream(self, tasks: list[Task], desc: str) -> None:
        queue = list(tasks)
        if not queue:
            return
        with progress.bar(total=len(queue), desc=desc, unit="job", leave=False) as bar:

            def grew(more: list[Task]) -> list[Task]:
                if more:
                    bar.total += len(more)
                    bar.refresh()
                return more

            if self.workers <= 1:
                while queue:
                    task = queue.pop(0)
                    queue += grew(task.done(task.fn(task.job.args)))
                    bar.update(1)
                return
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=worker_init,
                                     initargs=(share(self.workers), os.getpid())) as pool:  # fmt: skip
                # future -> (submission order, task): tasks that end together are handled in order
                pending = {pool.submit(t.fn, t.job.args): (k, t) for k, t in enumerate(queue)}
                seq = len(pending)
                try:
                    while pending:
                        finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                        for fut in sorted(finished, key=lambda f: pending[f][0]):
                            task = pending.pop(fut)[1]
                            for more in grew(task.done(fut.result())):
                                pending[pool.submit(more.fn, more.job.args)] = (seq, more)
                                seq += 1
                            bar.update(1)
                except BaseException:
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise

    def close(self) -> None:
        pass


# --------------------------------------------------------------------------- folders as bytes


def pack_dir(root: str | os.PathLike[str]) -> dict[str, bytes]:
    """The :func:`~bilateral_il.io.folder_files` of ``root`` (relative POSIX path -> bytes)."""
    root = Path(root)
    return {rel: (root / rel).read_bytes() for rel in folder_files(root)}


def unpack_dir(files: dict[str, bytes], dest: str | os.PathLike[str]) -> None:
    """Write ``files`` (from :func:`pack_dir`) below ``dest``."""
    dest = Path(dest)
    for rel, data in files.items():
        path = dest / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def _node_cache(digest: str, files: dict[str, bytes]) -> Path:
    """The folder ``files`` unpacked on this node, shared by the tasks that read it."""
    folder = Path(tempfile.gettempdir()) / "bilateral-il-ray" / "inputs" / digest
    if not folder.is_dir():
        try:
            with atomic_dir(folder) as tmp:
                unpack_dir(files, tmp)
        except OSError:
            if not folder.is_dir():  # another task on this node finished it first: fine
                raise
    return folder


def _ray_task(fn: JobFn, job: Job, shared_fs: bool, *inputs: Any) -> tuple[Any, Any]:
    """Runs on a Ray worker: stage the inputs, run ``fn``, return (result, output files or None)."""
    import torch

    torch.set_num_threads(1)  # the task declared its CPUs; equal results whatever the node
    if shared_fs:
        return fn(job.args), None
    args = dict(job.args)
    for key, (digest, files) in zip(job.inputs, inputs, strict=True):
        args[key] = str(_node_cache(digest, files))
    work = Path(tempfile.mkdtemp(prefix="bilateral-il-ray-job-"))
    try:
        if job.output:
            args[job.output] = str(work / "out")
        result = fn(args)
        files = pack_dir(work / "out") if job.output and (work / "out").is_dir() else None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return result, files


# --------------------------------------------------------------------------- ray


def require_ray():
    """Import Ray (with :data:`RAY_ENV`), or raise a one-line :class:`UserError`."""
    for k, v in RAY_ENV.items():
        os.environ.setdefault(k, v)
    try:
        import ray
    except ImportError:
        raise UserError(
            "--executor ray needs Ray, which is not installed; pip install -e '.[ray]' (ray[tune]) "
            "or use --executor local"
        ) from None
    return ray


#: Seconds a ``--ray-address`` has to accept a TCP connection before Ray is asked to join it
#: (Ray itself retries a dead address for a minute or more).
RAY_CONNECT_TIMEOUT_S = 5.0


def check_ray_address(address: str | None, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """One line (UserError) unless something listens at ``address``'s host and port.

    ``host:port`` (a head node's GCS) and ``ray://host:port`` (Ray Client) are tried with a TCP
    connect of at most ``timeout_s``; ``auto``, ``local``, None and other schemes are Ray's to
    resolve.
    """
    if not address or address in ("auto", "local"):
        return
    scheme, _, rest = address.rpartition("://")
    if scheme not in ("", "ray"):  # another client's scheme: Ray's to resolve
        return
    hostport = rest.split("/", 1)[0]
    host, sep, port_text = hostport.rpartition(":")
    host = host.strip("[]")  # [::1]:6379
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise UserError(
            f"--ray-address {address!r}: give HOST:PORT (e.g. 10.0.0.1:6379), ray://HOST:PORT or auto"
        )
    try:
        with socket.create_connection((host, int(port_text)), timeout=timeout_s):
            pass
    except socket.gaierror as exc:
        raise UserError(f"--ray-address {address}: unknown host {host!r} ({exc.strerror or exc})") from None
    except OSError as exc:
        why = "no answer" if isinstance(exc, TimeoutError) else (exc.strerror or type(exc).__name__)
        raise UserError(
            f"cannot connect to the Ray cluster at --ray-address {address}: {why} (waited at most "
            f"{timeout_s:g} s; is `ray start --head` running there?)"
        ) from None


def init_ray(address: str | None = None, num_cpus: int | None = None) -> bool:
    """Connect to the cluster at ``address``, or start a local instance; True if we started it.

    An already initialised Ray (a test's session, a notebook) is used as it is. The local
    instance declares ``num_cpus`` (default: this machine's cores) and no dashboard.
    """
    ray = require_ray()
    if ray.is_initialized():
        return False
    # workers import this package from the same place as the driver
    src = str(Path(__file__).resolve().parents[2])
    path = os.pathsep.join([src, *[p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]])
    runtime_env = {"env_vars": {"PYTHONPATH": path, **RAY_ENV}}
    kwargs: dict[str, Any] = {"include_dashboard": False, "runtime_env": runtime_env, "log_to_driver": False}
    if address:
        check_ray_address(address)  # a dead address: one line in seconds, not Ray's minute of retries
        try:
            ray.init(address=address, **{k: v for k, v in kwargs.items() if k != "include_dashboard"})
        except (ConnectionError, RuntimeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise UserError(
                f"cannot connect to the Ray cluster at --ray-address {address}: {first}"
            ) from None
    else:
        # "local": a new instance, even when `ray start` left a cluster on this machine
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, **kwargs)
    return True


class RayExecutor:
    """Every job a Ray task on the cluster at ``address`` (None: a local instance)."""

    name = "ray"

    def __init__(
        self, address: str | None = None, shared_fs: bool = False, num_cpus: int | None = None
    ) -> None:
        self._ray = require_ray()
        self._started = init_ray(address, num_cpus)
        self.address = address
        self.shared_fs = shared_fs
        self._remote = self._ray.remote(_ray_task)
        self._inputs: dict[str, tuple[str, Any]] = {}  # driver path -> (digest, object ref)

    def _input_ref(self, path: str) -> tuple[str, Any]:
        if path not in self._inputs:
            files = pack_dir(path)
            digest = files_hash(files)
            self._inputs[path] = (digest, self._ray.put((digest, files)))
        return self._inputs[path]

    def _submit(self, fn: JobFn, job: Job) -> Any:
        inputs = [] if self.shared_fs else [self._input_ref(job.args[k])[1] for k in job.inputs]
        task = self._remote.options(num_cpus=job.num_cpus, max_retries=0)
        return task.remote(fn, job, self.shared_fs, *inputs)

    def _collect(self, ref: Any, job: Job) -> Any:
        """The result of a finished task; its output folder written here (atomically)."""
        ray = self._ray
        try:
            result, files = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            cause = exc.as_instanceof_cause()
            if isinstance(cause, UserError):
                raise UserError(str(cause).strip().splitlines()[-1]) from None
            raise
        if files is not None and job.output:
            with atomic_dir(job.args[job.output]) as tmp:
                unpack_dir(files, tmp)
        return result

    def map(self, fn: JobFn, jobs: list[Job], desc: str, on_done: OnDone | None = None) -> list:
        ray = self._ray
        results: list[Any] = [None] * len(jobs)
        if not jobs:
            return results
        refs = {self._submit(fn, job): i for i, job in enumerate(jobs)}
        pending = list(refs)
        try:
            with progress.bar(total=len(jobs), desc=f"{desc} (ray)", unit="job", leave=False) as bar:
                while pending:
                    ready, pending = ray.wait(pending, num_returns=1)
                    i = refs[ready[0]]
                    results[i] = self._collect(ready[0], jobs[i])
                    if on_done:
                        on_done(i, results[i])
                    bar.update(1)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        return results

    def stream(self, tasks: list[Task], desc: str) -> None:
        ray = self._ray
        if not tasks:
            return
        refs = {self._submit(t.fn, t.job): t for t in tasks}
        pending = list(refs)
        try:
            with progress.bar(total=len(tasks), desc=f"{desc} (ray)", unit="job", leave=False) as bar:
                while pending:
                    ready, pending = ray.wait(pending, num_returns=1)
                    task = refs.pop(ready[0])
                    more = task.done(self._collect(ready[0], task.job))
                    for t in more:
                        ref = self._submit(t.fn, t.job)
                        refs[ref] = t
                        pending.append(ref)
                    if more:
                        bar.total += len(more)
                        bar.refresh()
                    bar.update(1)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False


def make_executor(
    kind: str, workers: int = 1, address: str | None = None, shared_fs: bool = False
) -> LocalExecutor | RayExecutor:
    """``local`` (``workers`` processes) or ``ray`` (``address``: a running cluster, else local)."""
    if kind == "local":
        if address:
            raise UserError("--ray-address needs --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(address, shared_fs=shared_fs)
    raise UserError(f"unknown executor {kind!r}; use local or ray")
