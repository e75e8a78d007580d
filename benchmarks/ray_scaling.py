"""``reproduce`` on Ray against the local executor, in one run; and a two-node local Ray cluster.

Each mode runs the same preset from scratch in a fresh folder and the tables are compared
with the first mode's (bit for bit, training wall times aside):

- ``local-w1`` / ``local-w2``: the local executor with 1 or 2 worker processes;
- ``ray``: a local Ray instance started by the driver (its start-up is in the total);
- ``cluster``: a two-node Ray cluster on this machine, ``ray start --head --num-cpus 1`` plus
  ``ray start --address HEAD --num-cpus 1`` (a worker node), joined with ``--ray-address``;
  a probe first shows tasks landing on both nodes. The nodes are stopped by killing the
  processes this script started (never ``ray stop``, which would stop every Ray on the host).

    python benchmarks/ray_scaling.py [--preset quick] [--modes local-w1 local-w2 ray cluster]

The paper preset takes about 23 min per mode on the 2-core machine; ``quick`` shows the same
ratios in minutes. Speed-ups are against ``local-w2`` and ``local-w1`` measured in this run.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bilateral_il.experiments.reproduce import PRESETS, reproduce
from bilateral_il.scaling.executors import RAY_ENV, LocalExecutor, RayExecutor

SRC = str(Path(__file__).resolve().parents[1] / "src")


def tables(out: Path) -> dict:
    res = json.loads((out / "report" / "results.json").read_text())
    for k in ("settings", "figure_paths"):
        res.pop(k)
    for row in res["train_rows"]:
        row.pop("wall_time_s")
    return res


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_bin() -> str:
    return str(Path(sys.executable).with_name("ray"))


def start_cluster(tmp: Path) -> tuple[str, list[subprocess.Popen]]:
    """A head node and a worker node (1 CPU each) on this machine; returns (address, processes)."""
    port = _free_port()
    env = {**os.environ, **RAY_ENV, "PYTHONPATH": SRC}
    common = ["--num-cpus", "1", "--block", "--disable-usage-stats"]
    head = subprocess.Popen([_ray_bin(), "start", "--head", "--port", str(port), "--include-dashboard=false",
                             "--node-ip-address", "127.0.0.1", *common], env=env, start_new_session=True,
                            stdout=open(tmp / "head.log", "w"), stderr=subprocess.STDOUT)  # fmt: skip
    address = f"127.0.0.1:{port}"
    time.sleep(8)
    worker = subprocess.Popen([_ray_bin(), "start", "--address", address, "--node-ip-address", "127.0.0.1",
                               *common], env=env, start_new_session=True,
                              stdout=open(tmp / "worker.log", "w"), stderr=subprocess.STDOUT)  # fmt: skip
    return address, [head, worker]


def stop_cluster(procs: list[subprocess.Popen]) -> None:
    """SIGTERM then SIGKILL the process groups of the nodes this script started."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for p in reversed(procs):
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
        time.sleep(3)
    for p in procs:
        p.wait()


def probe_nodes(ray) -> dict[str, int]:
    """Four 1-CPU tasks of 1 s each: on which nodes they ran (both, on a 2 x 1-CPU cluster)."""

    @ray.remote(num_cpus=1)
    def where() -> str:
        time.sleep(1.0)
        return ray.get_runtime_context().get_node_id()[:8]

    counts: dict[str, int] = {}
    for node in ray.get([where.remote() for _ in range(4)]):
        counts[node] = counts.get(node, 0) + 1
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick", choices=sorted(PRESETS))
    ap.add_argument("--modes", nargs="+", default=["local-w2", "local-w1", "ray", "cluster"],
                    choices=["local-w1", "local-w2", "ray", "cluster"])  # fmt: skip
    ap.add_argument("--keep", help="folder to keep the outputs in (default: a temp folder)")
    args = ap.parse_args()
    for k, v in RAY_ENV.items():
        os.environ.setdefault(k, v)
    rows, ref, notes = [], None, []
    with tempfile.TemporaryDirectory() as tmpname:
        root = Path(args.keep or tmpname)
        for mode in args.modes:
            out = root / f"{args.preset}-{mode}"
            procs: list[subprocess.Popen] = []
            t0 = time.perf_counter()
            try:
                if mode.startswith("local"):
                    ex = LocalExecutor(int(mode[-1]))
                elif mode == "ray":
                    ex = RayExecutor()
                else:
                    address, procs = start_cluster(root)
                    t0 = time.perf_counter()  # the cluster's own start-up is not the run's
                    ex = RayExecutor(address)
                    import ray

                    deadline = time.monotonic() + 120
                    while len(nodes := [n for n in ray.nodes() if n["Alive"]]) < 2:  # the worker joins
                        if time.monotonic() > deadline:
                            raise RuntimeError(f"the worker node did not join; see {root / 'worker.log'}")
                        time.sleep(1)
                    notes.append(f"cluster {address}: {len(nodes)} nodes alive, "
                                 f"{ray.cluster_resources().get('CPU', 0):g} CPUs; "
                                 f"probe tasks per node {probe_nodes(ray)}")  # fmt: skip
                t_init = time.perf_counter() - t0
                reproduce(str(out), PRESETS[args.preset], executor=ex)
                ex.close()
            finally:
                if procs:
                    stop_cluster(procs)
            total = time.perf_counter() - t0
            stages = json.loads((out / "timings.json").read_text())["seconds"]
            t = tables(out)
            ref = ref or t
            rows.append((mode, t_init, stages, total, t == ref))
            print(f"  {mode}: {total:.1f} s", flush=True)
    base = {m: tot for m, _, _, tot, _ in rows}
    print(f"reproduce --preset {args.preset} ({os.cpu_count()} CPU cores), tables against {rows[0][0]}:")
    for mode, t_init, stages, total, same in rows:
        parts = "  ".join(f"{k} {v:6.1f} s" for k, v in stages.items())
        vs = "  ".join(
            f"x{base[b] / total:.2f} vs {b}" for b in ("local-w2", "local-w1") if b in base and b != mode
        )
        print(f"  {mode:9s} start {t_init:4.1f} s  {parts}  total {total:6.1f} s  {vs}  "
              f"tables {'identical' if same else 'DIFFER'}")  # fmt: skip
    for n in notes:
        print(f"  {n}")


if __name__ == "__main__":
    from bilateral_il.experiments.provenance import print_provenance_at_exit

    print_provenance_at_exit()
    main()
