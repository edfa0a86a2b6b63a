"""``daqctl doctor``: what of the NI stack and the card was found, in plain words.

Each check prints one line, ``ok`` or ``FAIL`` followed by what was found and,
on failure, what to do. Later checks that depend on a failed one are skipped,
so the first ``FAIL`` is the one to fix.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TextIO

from daqctl.drivers.nidaqmx import GrpcLink
from daqctl.drivers.pci6733 import one_card_problem
from daqctl.errors import DaqctlError
from daqctl.rig import DaqConfig, Rig

_Say = Callable[[bool, str, str], None]


def run_doctor(rig: Rig, grpc_address: str | None, out: TextIO | None = None, *, link: GrpcLink | None = None) -> int:
    """Check nidaqmx, the C library or gRPC server, the device, its product type, the channels, and a 0 V self-test.

    Args:
        rig: The rig whose ``[daq]`` table names the device and model.
        grpc_address: ``"host:port"`` of an NI gRPC Device Server, or ``None`` for the local C library.
        out: Where the report goes (default: the standard output as it is when called).
        link: The gRPC link in full (TLS files); overrides ``grpc_address``.

    Returns:
        0 when every check passed, 1 otherwise.
    """
    report = out if out is not None else sys.stdout

    def say(ok: bool, what: str, detail: str) -> None:
        print(f"{'ok  ' if ok else 'FAIL'}  {what:<18} {detail}", file=report)

    try:
        from daqctl.drivers.nidaqmx import probe as probing

        version = probing.nidaqmx_version()
    except (ImportError, DaqctlError) as e:
        say(False, "nidaqmx", f"not importable ({e}); install it with: pip install 'nidaqmx[grpc]'")
        return 1
    say(True, "nidaqmx", f"package {version} imports")

    if link is None and grpc_address is not None:
        link = GrpcLink(grpc_address)
    if not _card_answers(rig.daq, link, say) or not _channels_on_the_card(rig.daq, say):
        return 1
    return _self_test(rig, link, say)


def _channels_on_the_card(daq: DaqConfig, say: _Say) -> bool:
    """The rig's channels are all on this one card: the self-test, as every run, opens them all."""
    problem = one_card_problem(daq)
    if problem is not None:
        say(False, "channels", str(problem))
        return False
    say(True, "channels", f"{', '.join(daq.channels)} on {daq.device}")
    return True


def _card_answers(daq: DaqConfig, link: GrpcLink | None, say: _Say) -> bool:
    """The driver (C library or gRPC server) answers, the device is there and is the model the rig says."""
    from daqctl.drivers.nidaqmx import probe as probing

    grpc_address = link.address if link is not None else None
    tls = " (TLS)" if link is not None and link.secure else ""
    where = f"NI gRPC Device Server at {grpc_address}{tls}" if grpc_address else "local NI-DAQmx C library"
    probe = probing.Probe(link=link)
    try:
        try:
            system = probe.connect()
        except DaqctlError as e:
            hint = (
                "start ni_grpc_device_server next to the card (or daqctl sim-grpc-server) and check host:port"
                if grpc_address
                else "install the NI-DAQmx driver (python -m nidaqmx installdriver) on this PC"
            )
            say(False, "driver", f"{where} not reachable: {e.message}; {hint}")
            return False
        say(True, "driver", f"{where} answers, NI-DAQmx {system.driver_version}")

        if daq.device not in system.devices:
            found = ", ".join(system.devices) or "no devices"
            say(False, "device", f"{daq.device} not found ({found}); set [daq].device in the rig or check NI MAX")
            return False
        say(True, "device", f"{daq.device} present")

        try:
            dev = probe.device(daq.device)
        except DaqctlError as e:
            say(False, "product type", f"could not read it: {e.message}")
            return False
        simulated = " (a simulated device)" if dev.is_simulated else ""
        if dev.product_type != daq.model:
            say(False, "product type", f"{daq.device} is a {dev.product_type}{simulated}, the rig says {daq.model}")
            return False
        say(True, "product type", f"{dev.product_type}{simulated}, as the rig says")
        return True
    finally:
        probe.close()


def _self_test(rig: Rig, link: GrpcLink | None, say: _Say) -> int:
    """Open the card (0 V on every channel), check the task reports done, and reach it from the watchdog."""
    from daqctl.drivers.nidaqmx import driver as nd
    from daqctl.watchdog.guard import check as check_watchdog

    driver = nd.NidaqmxDriver(rig.daq, link=link, program="daqctl doctor", rig_name=rig.name, exit_handlers=False)
    watchdog: tuple[bool, str] = (False, "not tried")
    try:
        driver.open()  # writes 0 V to every channel
        done = driver.self_test()
        if done:
            watchdog = check_watchdog(driver)  # what serve and run start: it must reach the card too
    except DaqctlError as e:
        say(False, "self-test", f"writing 0 V failed: {e.message}")
        return 1
    finally:
        try:
            driver.close()
        except DaqctlError as e:
            say(False, "self-test", f"closing the test tasks failed: {e.message}")
    if not done:
        say(False, "self-test", "0 V written, but the task does not report done")
        return 1
    say(True, "self-test", f"0 V written to {', '.join(driver.capabilities.channels)}; task state: done")
    ok, detail = watchdog
    hint = "" if ok else "; serve and run refuse to play without it (see deploy/WATCHDOG.md)"
    say(ok, "watchdog", detail + hint)
    return 0 if ok else 1
