"""Load benchmark of the control service (not a test): a real uvicorn process on the simulator.

Prints:

* requests/s of ``GET /status`` against ``GET /health`` (no auth, no service state) as the
  baseline measured the same way in the same run;
* p50/p99 latency of ``POST /jobs`` with 50 concurrent clients, each with a token of its own
  (each job is read and checked in the submission lane's worker and committed with fsync before
  its 202);
* the time from ``POST /estop`` to 0 V on every channel, as the controller measured it
  (``outputs_zeroed_s``), and end to end from the client (request sent → answer read), with
  a job playing each time.

Usage: ``python bench/bench_service.py [--requests 3000] [--concurrency 50]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import time

import httpx
from served import run_served

TOKEN = "bench-operator-token-0123456789"
STEP = {
    "pulse_ms": 20,
    "items": [
        {"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "holding_a": 1, "return_a": 7, "repeat": 1}
    ],
}


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


async def _rate(client: httpx.AsyncClient, path: str, n: int, concurrency: int) -> tuple[float, list[float]]:
    lat: list[float] = []
    todo = iter(range(n))

    async def worker() -> None:
        for _ in todo:
            t = time.perf_counter()
            r = await client.get(path)
            lat.append(time.perf_counter() - t)
            r.raise_for_status()

    t0 = time.perf_counter()
    await asyncio.gather(*(worker() for _ in range(concurrency)))
    return n / (time.perf_counter() - t0), lat


async def _submit(client: httpx.AsyncClient, n: int, concurrency: int) -> list[float]:
    lat: list[float] = []
    todo = iter(range(n))

    async def worker(k: int) -> None:
        # each client its own operator token: the service lets one token have only a few
        # submissions in flight (429 beyond), and 50 clients are 50 lab scripts, not one
        headers = {"Authorization": f"Bearer {_client_token(k)}"}
        for i in todo:
            t = time.perf_counter()
            r = await client.post("/api/v1/jobs", json={"sequence": {**STEP, "name": f"bench-{i}"}}, headers=headers)
            lat.append(time.perf_counter() - t)
            assert r.status_code == 202, r.text

    await asyncio.gather(*(worker(k) for k in range(concurrency)))
    return lat


def _client_token(k: int) -> str:
    return f"bench-client-{k:03d}-token-0123456789"


async def bench(url: str, requests: int, concurrency: int, estops: int) -> None:
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    headers = {"Authorization": f"Bearer {TOKEN}"}
    async with httpx.AsyncClient(base_url=url, headers=headers, limits=limits, timeout=60) as c:
        await _rate(c, "/api/v1/health", 200, concurrency)  # warm the connections
        health_rps, health_lat = await _rate(c, "/api/v1/health", requests, concurrency)
        status_rps, status_lat = await _rate(c, "/api/v1/status", requests, concurrency)
        print(
            f"GET /health  {health_rps:8.0f} req/s  p50 {_pct(health_lat, 0.5) * 1e3:6.2f} ms  "
            f"p99 {_pct(health_lat, 0.99) * 1e3:6.2f} ms  (baseline)"
        )
        print(
            f"GET /status  {status_rps:8.0f} req/s  p50 {_pct(status_lat, 0.5) * 1e3:6.2f} ms  "
            f"p99 {_pct(status_lat, 0.99) * 1e3:6.2f} ms  ({status_rps / health_rps:.2f}× baseline)"
        )

        # The e-stop holds the queue, so the jobs below are committed and validated but not played:
        # what is measured is the API path (validate + journal fsync), not the queue's length.
        await c.post("/api/v1/estop", json={"reason": "bench: hold the queue"})
        n_jobs = max(concurrency * 4, 200)
        lat = await _submit(c, n_jobs, concurrency)
        print(
            f"POST /jobs   {n_jobs} jobs, {concurrency} concurrent clients: p50 {_pct(lat, 0.5) * 1e3:7.2f} ms  "
            f"p99 {_pct(lat, 0.99) * 1e3:7.2f} ms  max {max(lat) * 1e3:7.2f} ms"
        )
        base_p50 = _pct(health_lat, 0.5)
        print(f"             p50 is {_pct(lat, 0.5) / base_p50:.1f}× /health's p50 at the same concurrency")
        # Clear: reset fails nothing; cancel what the bench queued so the e-stop runs find it empty.
        await c.post("/api/v1/estop", json={"reason": "bench: fail the bench queue"})
        await c.post("/api/v1/estop/reset")

        controller_s: list[float] = []
        e2e_s: list[float] = []
        long_job = {
            "pulse_ms": 20,
            "items": [
                # an e-stop mid-step leaves the corners unknown: each run homes the MPMs first
                {"type": "home", "corner": "x-y-"},
                {
                    "type": "step",
                    "axis": "x",
                    "direction": "+",
                    "driving_a": 3,
                    "holding_a": 1,
                    "return_a": 7,
                    "repeat": 100,
                }
            ],
        }
        for _ in range(estops):
            job_id = (await c.post("/api/v1/jobs", json={"sequence": long_job})).json()["id"]
            for _ in range(500):  # until it plays (bounded: 5 s)
                st = (await c.get("/api/v1/status")).json()
                if st["running_job"] == job_id and any(v != 0.0 for v in st["outputs_v"].values()):
                    break
                await asyncio.sleep(0.01)
            t = time.perf_counter()
            r = await c.post("/api/v1/estop", json={"reason": "bench"})
            e2e_s.append(time.perf_counter() - t)
            controller_s.append(r.json()["outputs_zeroed_s"])
            for _ in range(500):
                if (await c.get(f"/api/v1/jobs/{job_id}")).json()["state"] != "running":
                    break
                await asyncio.sleep(0.01)
            st = (await c.get("/api/v1/status")).json()
            assert all(v == 0.0 for v in st["outputs_v"].values()), st["outputs_v"]
            await c.post("/api/v1/estop/reset")
        print(
            f"e-stop → 0 V, controller (estop() call):  median {statistics.median(controller_s) * 1e6:8.1f} µs  "
            f"max {max(controller_s) * 1e6:8.1f} µs  ({estops} runs, a job playing each time)"
        )
        print(
            f"e-stop → answer, client end to end:       median {statistics.median(e2e_s) * 1e3:8.2f} ms  "
            f"max {max(e2e_s) * 1e3:8.2f} ms  (/health p50 {base_p50 * 1e3:.2f} ms)"
        )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--requests", type=int, default=3000)
    p.add_argument("--concurrency", type=int, default=50)
    p.add_argument("--estops", type=int, default=20)
    args = p.parse_args()
    clients = [{"name": f"client-{k}", "role": "operator", "token": _client_token(k)} for k in range(args.concurrency)]
    env = {"DAQCTL_API_TOKEN": TOKEN, "DAQCTL_TOKENS": json.dumps(clients)}

    def run(url: str) -> None:
        asyncio.run(bench(url, args.requests, args.concurrency, args.estops))

    return run_served(env, run, backend="sim", sim_speed=5)


if __name__ == "__main__":
    sys.exit(main())
