"""`RayExecutor`: each run is a Ray task, so a study spreads over every node of a Ray cluster.

The fan-out is Ray's own pattern: `study.worker.execute_run` (the same worker function the local
executors call) becomes a remote function, `submit` is `.options(num_cpus=, num_gpus=).remote(task)` and
`wait` is `ray.wait(refs, num_returns=1, timeout=...)` followed by `ray.get` on the ready ref.

Resources are declared per run, not per executor: a run asks for `train.num_threads` CPUs and,
when `train.device` is CUDA, one GPU. Ray then packs runs onto nodes: two 1-thread runs share a
2-CPU machine, a 2-thread run waits for a free pair. `train()` sets torch's threads to the same
number, and Ray sets `OMP_NUM_THREADS` to it in the worker, so the declaration is also the use.

Two ways in:

- no address: `ray.init(address="local", num_cpus=...)` starts a private Ray on this machine
  for the study and stops it at the end. `"local"` and not Ray's default, which would silently
  join whichever cluster was started last on the machine (another user's, say).
- an address (`auto` or `HOST:PORT`): join a running cluster (`ray start --head` on one node,
  `ray start --address HEAD:PORT` on the others). The workers must import demolearn (install it
  on every node) and see the datasets and run folders at the same paths (a shared file system),
  since a `RunTask` carries absolute paths and the worker writes its run folder where it is told.

Ray's task retries are off (`max_retries=0`): a worker that dies (out of memory, a segfault in
the simulator) comes back as a failed outcome, and the driver's own policy (`--retry-failed`)
decides whether the run trains again, as with the other executors.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from demolearn.errors import DemolearnError
from demolearn.study.outcome import RunOutcome, RunTask, one_line
from demolearn.study.worker import execute_run

OBJECT_STORE_BYTES = 200 * 1024 * 1024
"""Object store of a local Ray: outcomes are kilobytes, so Ray's default (30% of RAM) is waste."""

RAYLET_START_WAIT_S = "600"
"""How long a local Ray's raylet waits for its Python agents to come up (`RAY_raylet_start_wait_time_s`,
unless already set). Ray's 30 s fails a start on saturated CPUs ("The current node timed out during
startup", seen here with both cores training); a healthy start takes about 3 s either way."""


def run_resources(config: dict[str, Any]) -> tuple[float, float]:
    """(num_cpus, num_gpus) a run declares: its torch threads, and one GPU for a CUDA device."""
    train = config.get("train", {})
    cpus = float(max(1, int(train.get("num_threads", 1))))
    gpus = 1.0 if str(train.get("device", "cpu")).startswith("cuda") else 0.0
    return cpus, gpus


def _use_cluster_token() -> None:
    """Send the machine's Ray token when joining a cluster, as `ray start --head` uses it.

    Ray 2.60 turns token authentication on for a head that finds `~/.ray/auth_token` (any earlier
    local `ray.init` writes one) but not for a client joining it, whose calls are then refused
    ("InvalidAuthToken"). An explicit `RAY_AUTH_MODE` is left as it is.
    """
    token = (
        os.environ.get("RAY_AUTH_TOKEN")
        or os.environ.get("RAY_AUTH_TOKEN_PATH")
        or (Path.home() / ".ray" / "auth_token").is_file()
    )
    if "RAY_AUTH_MODE" not in os.environ and token:
        os.environ["RAY_AUTH_MODE"] = "token"


class RayExecutor:
    """Runs are Ray tasks on a local Ray (no address) or on an existing cluster (`address`)."""

    def __init__(self, address: str | None = None, *, num_cpus: int | None = None, num_gpus: int | None = None) -> None:
        """Start (or join) Ray; `num_cpus` / `num_gpus` size a local Ray only (default: this machine)."""
        if address is not None:
            _use_cluster_token()  # before `import ray`: Ray reads its auth mode when imported
        try:
            import ray
        except ImportError:  # pragma: no cover - ray is a dependency; this guards a broken install
            raise DemolearnError("ray is not installed", "pip install -e . (or use --executor process)") from None
        self._ray = ray
        self._owns_ray = False
        if not ray.is_initialized():
            # The driver's environment reaches local workers; the package is found via its install.
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
            if address is None:
                os.environ.setdefault("RAY_raylet_start_wait_time_s", RAYLET_START_WAIT_S)
                try:
                    ray.init(
                        address="local",
                        num_cpus=num_cpus or os.cpu_count() or 1,
                        num_gpus=num_gpus,
                        object_store_memory=OBJECT_STORE_BYTES,
                        **kwargs,
                    )
                except Exception as exc:  # Ray raises a bare Exception for a node that did not start
                    if "timed out during startup" not in str(exc):
                        raise
                    raise DemolearnError(
                        f"the local Ray did not start: {one_line(exc)}",
                        "retry when the CPUs are less busy, raise "
                        "RAY_raylet_start_wait_time_s, or use --executor process",
                    ) from None
            else:
                try:
                    ray.init(address=address, **kwargs)
                except ConnectionError as exc:
                    raise DemolearnError(
                        f"no Ray cluster at --address {address}: {one_line(exc)}",
                        "start one (ray start --head --port PORT) or leave --address out to run on a local Ray",
                    ) from None
            self._owns_ray = True
        self._remote = ray.remote(max_retries=0)(execute_run)
        self._run_ids: dict[Any, str] = {}

    def capacity(self) -> dict[str, float]:
        """The cluster's total resources (`CPU`, `GPU`, ...)."""
        return {k: float(v) for k, v in self._ray.cluster_resources().items()}

    def _check_fits(self, run_id: str, cpus: float, gpus: float) -> None:
        """A run larger than any node would wait in Ray's queue forever: say so instead."""
        nodes = [n.get("Resources", {}) for n in self._ray.nodes() if n.get("Alive")]
        if not any(r.get("CPU", 0) >= cpus and r.get("GPU", 0) >= gpus for r in nodes):
            biggest = max((r.get("CPU", 0) for r in nodes), default=0)
            raise DemolearnError(
                f"run {run_id} needs {cpus:g} CPUs and {gpus:g} GPUs; no Ray node has them (largest: {biggest:g} CPUs)",
                "lower train.num_threads (--set train.num_threads=N), use train.device=cpu, or add a bigger node",
            )

    def submit(self, task: RunTask) -> object:
        cpus, gpus = run_resources(task.config)
        self._check_fits(task.run_id, cpus, gpus)
        ref = self._remote.options(num_cpus=cpus, num_gpus=gpus, name=f"run-{task.run_id}").remote(task)
        self._run_ids[ref] = task.run_id
        return ref

    def wait(self, handles: Sequence[object], timeout: float | None = None) -> list[tuple[object, RunOutcome]]:
        refs = [h for h in handles if h in self._run_ids]
        if not refs:
            return []
        ready, _ = self._ray.wait(refs, num_returns=1, timeout=timeout)
        out: list[tuple[object, RunOutcome]] = []
        for ref in ready:
            run_id = self._run_ids.pop(ref)
            try:
                outcome = self._ray.get(ref)
            except Exception as exc:  # noqa: BLE001 - the worker died (out of memory, a crash, a lost node)
                outcome = RunOutcome(run_id, ok=False, node="?", wall_s=0.0, error=one_line(exc))
            out.append((ref, outcome))
        return out

    def close(self) -> None:
        """Cancel what is still queued or running, and stop (or leave) Ray if this executor started it."""
        for ref in list(self._run_ids):
            try:
                self._ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001, S110 - already finished or its node is gone
                pass
        self._run_ids.clear()
        if self._owns_ray:
            self._ray.shutdown()
