"""What one owner of the card and bounded RPCs cost on the NI path (not a test).

The real nidaqmx client over gRPC on 127.0.0.1 against the simulated device server
(real time), each number against a baseline measured the same way in the same run:

* open (connect, lock, product type, reservation, owner record, zero and main tasks, 0 V)
  against a bare ``nidaqmx.Task`` create + close over the same server;
* the e-stop's path, abort then 0 V, mid-generation, against one bare on-demand 0 V write;
* a second owner refused (``card Dev1 is in use by ...``) against the same bare write;
* a frozen link (the server stops answering): how long the abort and zero take to give
  ``DeviceLost`` against the link's abort deadline.

Usage: ``python bench/bench_nidaqmx_grpc.py [--repeat 20]``
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import grpc
import nidaqmx
import numpy as np
from nidaqmx.stream_writers import AnalogMultiChannelWriter

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daqctl.drivers.base import Timing  # noqa: E402
from daqctl.drivers.nidaqmx import GrpcLink, NidaqmxDriver  # noqa: E402
from daqctl.drivers.ownership import CardInUse  # noqa: E402
from daqctl.errors import DeviceLost  # noqa: E402
from daqctl.rig import load_rig  # noqa: E402  -- after the path is set
from daqctl.sim_backend.grpc_server import start_server  # noqa: E402
from tests.proxy import FreezingProxy  # noqa: E402

ALL = tuple(f"ao{i}" for i in range(8))


def _median_ms(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--repeat", type=int, default=20)
    args = p.parse_args()
    os.environ["DAQCTL_LOCK_DIR"] = tempfile.mkdtemp(prefix="bench-locks-")
    rig = load_rig(ROOT / "deploy" / "rigs" / "daa-2x2.toml")
    srv = start_server(rig, speed=1.0, physics=False)
    channel = grpc.insecure_channel(srv.address)
    try:

        def bare_task() -> None:
            t = nidaqmx.Task("bare", grpc_options=nidaqmx.GrpcSessionOptions(channel, "bare"))
            t.close()

        zero_task = nidaqmx.Task("bare-zero", grpc_options=nidaqmx.GrpcSessionOptions(channel, "bare-zero"))
        zero_task.ao_channels.add_ao_voltage_chan("Dev1/ao0:7")
        writer = AnalogMultiChannelWriter(zero_task.out_stream, auto_start=True)

        def bare_zero() -> None:
            writer.write_one_sample(np.zeros(8))

        base_open = _median_ms(bare_task, args.repeat)
        base_zero = _median_ms(bare_zero, args.repeat)
        zero_task.close()

        def open_close() -> None:
            d = NidaqmxDriver(rig.daq, grpc_address=srv.address, exit_handlers=False)
            d.open()
            d.close()

        owned_open = _median_ms(open_close, args.repeat)

        d = NidaqmxDriver(rig.daq, grpc_address=srv.address, exit_handlers=False)
        d.open()
        estop = []
        for _ in range(args.repeat):
            v = np.full((8, 200_000), 1.0)
            v[:, -1] = 0.0
            d.configure(Timing(ALL, 100_000.0, v.shape[1]))
            d.write(v)
            d.start()
            time.sleep(0.05)
            t0 = time.perf_counter()
            d.abort()
            estop.append(time.perf_counter() - t0)
            assert srv.card.all_zero()
        estop_ms = statistics.median(estop) * 1e3

        def refused() -> None:
            other = NidaqmxDriver(
                rig.daq, grpc_address=srv.address, exit_handlers=False, lock_directory=Path(tempfile.mkdtemp())
            )
            try:
                other.open()
            except CardInUse:
                return
            raise AssertionError("not refused")

        refused_ms = _median_ms(refused, args.repeat)
        d.close()

        proxy = FreezingProxy(srv.address)
        link = GrpcLink(proxy.address)
        frozen = NidaqmxDriver(rig.daq, link=link, exit_handlers=False)
        frozen.open()
        v = np.full((8, 500_000), 1.0)
        v[:, -1] = 0.0
        frozen.configure(Timing(ALL, 100_000.0, v.shape[1]))
        frozen.write(v)
        frozen.start()
        proxy.freeze()
        t0 = time.perf_counter()
        with contextlib.suppress(DeviceLost):
            frozen.abort()
        lost_s = time.perf_counter() - t0
        with contextlib.suppress(DeviceLost):
            frozen.close()
        proxy.close()
    finally:
        channel.close()
        for t in srv.sessions.reset():
            t.abort()
        srv.stop()
    rows = [
        ("open (owned)", owned_open, "bare task create+clear", base_open),
        ("e-stop abort + 0 V", estop_ms, "bare 0 V write", base_zero),
        ("second owner refused", refused_ms, "bare 0 V write", base_zero),
        ("frozen link: DeviceLost", lost_s * 1e3, "the link's abort deadline", link.abort_timeout_s * 1e3),
    ]
    for what, ms, baseline, base_ms in rows:
        print(f"{what:<24} {ms:9.2f} ms   {baseline:<26} {base_ms:8.2f} ms   x{ms / base_ms:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
