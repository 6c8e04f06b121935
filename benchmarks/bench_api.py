"""Read throughput of the HTTP API: ``GET /v1/simulations`` against ``GET /v1/health``.

Starts ``demcal serve`` (no workers) on a fresh database, queues ``--simulations`` simulations
of ``--replicates`` runs each (nothing runs: the list shows them queued), then hits each path
from ``--clients`` threads for ``--seconds`` and prints requests per second and the ratio.

    python benchmarks/bench_api.py --clients 20 --seconds 10
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

import httpx

from service.testing import ServerProcess


def hammer(url: str, clients: int, seconds: float) -> float:
    """Requests per second that ``clients`` threads get through ``url`` (each its own client)."""
    stop = time.monotonic() + seconds
    counts = [0] * clients
    errors: list[int] = []

    def one(i: int) -> None:
        with httpx.Client(timeout=30) as c:
            while time.monotonic() < stop:
                r = c.get(url)
                if r.status_code != 200:
                    errors.append(r.status_code)
                counts[i] += 1

    threads = [threading.Thread(target=one, args=(i,)) for i in range(clients)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise RuntimeError(f"{len(errors)} failed requests: {sorted(set(errors))}")
    return sum(counts) / (time.monotonic() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clients", type=int, default=20)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--simulations", type=int, default=100)
    p.add_argument("--replicates", type=int, default=3)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        server = ServerProcess(Path(tmp) / "bench.sqlite", workers=0, log_level="warning")
        server.start()
        try:
            with httpx.Client(base_url=server.url, timeout=60) as c:
                for seed in range(args.simulations):
                    r = c.post("/v1/simulations", json={"seed": seed,
                                                        "replicates": args.replicates})
                    r.raise_for_status()
            health = hammer(server.url + "/v1/health", args.clients, args.seconds)
            sims = hammer(server.url + "/v1/simulations", args.clients, args.seconds)
        finally:
            server.stop()
    print(f"{args.clients} clients, {args.simulations} simulations x {args.replicates} runs: "
          f"/v1/health {health:.0f} req/s, /v1/simulations {sims:.0f} req/s, "
          f"ratio {health / sims:.1f}")


if __name__ == "__main__":
    main()
