"""A two-node Ray cluster simulated on one machine, and a run that collects on it.

``ray start --head`` and ``ray start --address=...`` on loopback (one CPU each) make two Ray nodes; then
``marl_trl.train(..., collector="ray", num_workers=2, ray_address=<head>)`` connects to that cluster instead of
starting a local instance. Each collector worker asks for one CPU and each node has one, so Ray must place one
worker on each node. The same call goes to a real cluster with the head's address (every node needs marl-trl
installed, as it needs torch). Results: one row of benchmark ``ray_two_nodes`` in the results store.

    python benchmarks/ray_two_nodes.py --frames 16000
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from results_io import machine, save

import marl_trl

RAY = os.path.join(os.path.dirname(sys.executable), "ray")


def ray_cli(*args: str) -> str:
    out = subprocess.run([RAY, *args], capture_output=True, text=True, timeout=180)
    if out.returncode != 0:
        raise RuntimeError(f"ray {' '.join(args)} failed:\n{out.stdout}\n{out.stderr}")
    return out.stdout


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--port", type=int, default=6391)
    p.add_argument("--frames", type=int, default=16_000)
    p.add_argument("--algorithm", default="vdn")
    args = p.parse_args()
    address = f"127.0.0.1:{args.port}"
    common = ["--node-ip-address=127.0.0.1", "--num-cpus=1", "--disable-usage-stats"]
    ray_cli("start", "--head", f"--port={args.port}", "--include-dashboard=false", *common)
    try:
        ray_cli("start", f"--address={address}", *common)
        deadline = time.time() + 120
        while True:  # the second node registers with the head after `ray start` returns
            status = ray_cli("status", f"--address={address}")
            active = status.split("Active:")[1].split("Pending:")[0]
            nodes = active.count("node_")
            if nodes >= 2 or time.time() > deadline:
                break
            time.sleep(2)
        print(status)
        if nodes < 2:
            raise RuntimeError(f"the second Ray node did not join within 120 s:\n{status}")
        start = time.perf_counter()
        result = marl_trl.train(args.algorithm, env="navigation", env_kwargs={"observe_agents": True},
                                total_frames=args.frames, collector="ray", num_workers=2, ray_address=address,
                                progress=False, logger=None, heldout_episodes=200)
        h = result.history
        row = {"algorithm": args.algorithm, "address": address, "nodes": nodes, "frames": h[-1]["frames"],
               "loop_s": round(h[-1]["wall_time"], 2), "total_s": round(time.perf_counter() - start, 2),
               "fps": round(h[-1]["frames"] / h[-1]["wall_time"], 1), "score": result.normalized_score,
               "machine": machine()}
        print(row)
        save("ray_two_nodes", row)
    finally:
        ray_cli("stop", "--force")
    return 0


if __name__ == "__main__":
    sys.exit(main())
