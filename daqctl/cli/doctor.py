"""``daqctl doctor``: what of the NI stack and the cards was found, in plain words.

Each check prints one line, ``ok`` or ``FAIL`` followed by what was found and,
on failure, what to do. Later checks that depend on a failed one are skipped,
so the first ``FAIL`` is the one to fix. A rig of several cards is checked card
by card (each present, a PCI-6733, its own channels), then opened whole: every
card's self-test and one watchdog armed for them all.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any, TextIO

from daqctl.drivers.cards import CardRole, card_roles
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
    if not _card_answers(rig.daq, link, say):
        return 1
    if not all(_channels_on_the_card(rig.daq, role, say) for role in card_roles(rig.daq)):
        return 1
    return _self_test(rig, link, say)


def _channels_on_the_card(daq: DaqConfig, role: CardRole, say: _Say) -> bool:
    """The card's channels are all on it: the self-test, as every run, opens them all."""
    problem = one_card_problem(daq, role if daq.several_cards else None)
    if problem is not None:
        say(False, "channels", str(problem))
        return False
    say(True, "channels", f"{', '.join(role.channels)} on {role.device}")
    return True


def _card_answers(daq: DaqConfig, link: GrpcLink | None, say: _Say) -> bool:
    """The driver (C library or gRPC server) answers, every card is there and is the model the rig says."""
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
        return all(_device_is_the_rigs(probe, system.devices, role.device, daq, say) for role in card_roles(daq))
    finally:
        probe.close()


def _device_is_the_rigs(probe: Any, devices: Sequence[str], device: str, daq: DaqConfig, say: _Say) -> bool:
    """``device`` is there and is the model the rig says."""
    if device not in devices:
        found = ", ".join(devices) or "no devices"
        where = "[[daq.cards]]" if daq.several_cards else "[daq].device"
        say(False, "device", f"{device} not found ({found}); set {where} in the rig or check NI MAX")
        return False
    say(True, "device", f"{device} present")
    try:
        dev = probe.device(device)
    except DaqctlError as e:
        say(False, "product type", f"could not read {device}'s: {e.message}")
        return False
    simulated = " (a simulated device)" if dev.is_simulated else ""
    if dev.product_type != daq.model:
        say(False, "product type", f"{device} is a {dev.product_type}{simulated}, the rig says {daq.model}")
        return False
    say(True, "product type", f"{dev.product_type}{simulated}, as the rig says")
    return True


def _self_test(rig: Rig, link: GrpcLink | None, say: _Say) -> int:
    """Open every card (0 V on every channel), check each task reports done, and reach them all from the watchdog."""
    from daqctl.drivers.nidaqmx import driver as nd
    from daqctl.watchdog.guard import check as check_watchdog

    drivers = nd.nidaqmx_cards(rig.daq, link=link, program="daqctl doctor", rig_name=rig.name, exit_handlers=False)
    guarded: Any = next(iter(drivers.values()))
    if len(drivers) > 1:
        from daqctl.drivers.card_set import CardSet

        guarded = CardSet(rig.daq, lambda role: drivers[role.device])  # opens every card's lock together
    watchdog: tuple[bool, str] = (False, "not tried")
    not_done: list[str] = []
    try:
        guarded.open()  # writes 0 V to every channel of every card
        not_done = [dev for dev, d in drivers.items() if not d.self_test()]
        if not not_done:
            watchdog = check_watchdog(guarded)  # what serve and run start: it must reach every card too
    except DaqctlError as e:
        say(False, "self-test", f"writing 0 V failed: {e.message}")
        return 1
    finally:
        try:
            guarded.close()
        except DaqctlError as e:
            say(False, "self-test", f"closing the test tasks failed: {e.message}")
    if not_done:
        say(False, "self-test", f"0 V written, but the task of {', '.join(not_done)} does not report done")
        return 1
    for dev, d in drivers.items():
        say(True, "self-test", f"0 V written to {', '.join(d.capabilities.channels)} of {dev}; task state: done")
    ok, detail = watchdog
    hint = "" if ok else "; serve and run refuse to play without it (see deploy/WATCHDOG.md)"
    say(ok, "watchdog", detail + hint)
    return 0 if ok else 1
