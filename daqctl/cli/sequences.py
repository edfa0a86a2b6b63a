"""``daqctl run``, ``validate`` and ``plot``: a sequence file played, checked, or drawn.

A sequence is read and judged against the rig before any card is opened: a refused
document lists every problem at once and plays nothing.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import shtab

from daqctl.cli._common import (
    EXIT_INTERRUPTED,
    ColdClock,
    add_command,
    backend_args,
    complete,
    grpc_link,
    read_document,
    rig_arg,
)
from daqctl.errors import ConfigError, DaqError, SequenceError
from daqctl.jsonio import loads_strict
from daqctl.models import SequenceSummary
from daqctl.rig import Rig, load_rig
from daqctl.sequences import Sequence, parse_sequence, parse_sequence_json, readable_items


def _load_inputs(args: argparse.Namespace) -> tuple[Rig, Sequence]:
    rig = load_rig(args.rig)
    path = Path(args.sequence)
    return rig, parse_sequence_json(read_document(path, "sequence"), str(path))


def _read_sequence(args: argparse.Namespace, controller: Any) -> Sequence:
    """The sequence file, read for ``controller``'s rig; refused with every problem at once.

    A document the schema refuses is still judged item by item against the rig (its
    interlocks from ``controller``'s state), so one refusal lists every problem
    (:meth:`~daqctl.control.controller.RigController.every_problem`); nothing is played.
    """
    path = Path(args.sequence)
    data = loads_strict(read_document(path, "sequence"), str(path))
    try:
        return parse_sequence(data, str(path))
    except SequenceError as e:
        part = readable_items(data)
        if part is None:
            raise
        raise controller.every_problem(e, *part) from None


def _print_summary(s: SequenceSummary, out: Any) -> None:
    print(
        f"duration        {s.duration_s:.6f} s ({s.samples_per_channel} samples/channel at {s.sample_rate_hz:g} Hz)",
        file=out,
    )
    print(f"pulses          {s.pulse_count} ({s.step_count} displacement steps, {s.ramp_count} ramps)", file=out)
    if s.outcome:
        print(f"outcome         {s.outcome}", file=out)
    print("coil            peak A   I²t headroom   duty", file=out)
    for coil, peak in s.peak_current_a.items():
        print(
            f"  {coil:<12} {peak:7.3f}   {s.i2t_headroom.get(coil, 1.0):12.1%}   {s.duty_peak.get(coil, 0.0):5.1%}",
            file=out,
        )
    print("final corners   " + ", ".join(f"{a} {c or 'unknown'}" for a, c in s.final_corners.items()), file=out)
    for card in s.cards or ():
        start = "" if card.start_sample is None and card.outputs is None else f"  start sample {card.start_sample}"
        if card.start_sample is None and card.outputs is not None:
            start = "  never started"
        if card.first_driven_sample is not None:
            start += f", first off 0 V at sample {card.first_driven_sample}"
        outputs = f"  outputs {card.outputs}" if card.outputs is not None else ""
        print(f"card {card.device:<10} {card.role:<6}  {len(card.channels)} channels{start}{outputs}", file=out)
    if s.plate is not None:
        dx, dy = s.plate.displacement_um
        turned = "" if s.plate.final_rotation_mrad is None else f", turned {s.plate.final_rotation_mrad:.3f} mrad"
        print(f"plate           moved ({dx:.2f}, {dy:.2f}) µm in {len(s.plate.steps_um)} steps{turned}", file=out)


def _build(args: argparse.Namespace, rig: Rig, *, realtime: bool) -> Any:
    """The controller a run plays on: the backend, its link and the simulator's pace from the flags."""
    from daqctl.backends import build_controller

    speed = math.inf
    if args.backend == "sim" and (realtime or args.sim_speed is not None):
        speed = args.sim_speed or 1.0
    link = grpc_link(args)
    if link is not None and args.backend != "nidaqmx":
        raise ConfigError("--grpc needs --backend nidaqmx", code="config.backend")
    _state_dir_is_for_the_simulator(args)
    return build_controller(rig, args.backend, link=link, speed=speed, program="daqctl run", take_over=args.take_over)


def cmd_run(args: argparse.Namespace) -> int:
    """Play a sequence and print its summary."""
    from daqctl.control import RigController
    from daqctl.terminal import SequenceWatch, cli_display

    rig = load_rig(args.rig)
    # Read before the card is opened; a refused document is judged further from cold (what its
    # items ask for alone does not depend on the heat), and nothing opens or plays.
    seq = _read_sequence(args, RigController(rig, ColdClock()))  # type: ignore[arg-type]  # only clock_s()
    controller = _build(args, rig, realtime=args.realtime)
    opened = False
    try:
        with controller, _shared_heat(args, controller):
            opened = True  # a refused or failed open wrote nothing: the card is not ours to report on
            real_time = args.backend == "nidaqmx" or args.realtime or args.sim_speed is not None
            display = cli_display(json=args.json, forced=args.progress, waits=real_time)
            with display, SequenceWatch(display, controller):
                # run() compiles and checks every interlock before the first sample is written.
                summary = controller.run(seq)
    except DaqError:
        if opened and controller.outputs != "zero":
            print("error: the outputs could NOT be confirmed at 0 V; switch the converters off", file=sys.stderr)
        raise
    except KeyboardInterrupt:
        # The player aborted and wrote 0 V, and close() wrote it again; say so only if one succeeded.
        if controller.outputs == "zero":
            print("interrupted: outputs zeroed", file=sys.stderr)
        else:
            print(
                "interrupted: the outputs could NOT be confirmed at 0 V; switch the converters off and check the rig",
                file=sys.stderr,
            )
        return EXIT_INTERRUPTED
    if args.json:
        print(summary.model_dump_json(indent=2, exclude_none=True))
    else:
        _print_summary(summary, sys.stdout)
    return 0 if summary.outcome == "completed" else 1


def cmd_validate(args: argparse.Namespace) -> int:
    """Compile and check a sequence without playing it."""
    from daqctl.control import RigController

    rig = load_rig(args.rig)
    # Validation needs no card: only the rig's limits and a clock starting cold.
    controller = RigController(rig, ColdClock())  # type: ignore[arg-type]  # only clock_s() is used
    with _shared_heat(args, controller):
        seq = _read_sequence(args, controller)
        summary = controller.validate(seq)
    if args.json:
        print(summary.model_dump_json(indent=2, exclude_none=True))
    else:
        print("valid")
        _print_summary(summary, sys.stdout)
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Draw each coil's current waveform to a PNG."""
    from daqctl.cli.plot import plot_compiled
    from daqctl.sequences import compile_sequence

    rig, seq = _load_inputs(args)
    compiled = compile_sequence(rig, seq)
    plot_compiled(compiled, args.output)
    print(f"wrote {args.output}")
    return 0


def _state_dir_is_for_the_simulator(args: argparse.Namespace) -> None:
    """A real card's heat is in its own state file, which every run reads: ``--state-dir`` would be a second one."""
    if getattr(args, "state_dir", None) is not None and getattr(args, "backend", "sim") == "nidaqmx":
        raise ConfigError(
            "--state-dir is for the simulator: on a real card every run starts from the card's own state "
            "(heat, e-stop latch, corners) beside its lock, with no flag",
            code="config.state_dir",
        )


@contextmanager
def _shared_heat(args: argparse.Namespace, controller: Any) -> Iterator[None]:
    """``--state-dir``: the coils' heat in the service's journal there, read before the check, saved after.

    For the simulator (and ``validate``); a real card's controller read the card's own state when it opened.
    """
    if args.state_dir is None:
        yield
        return
    from api.container import JOURNAL_FILE
    from daqctl.service.journal import Journal, JournalHeatStore

    journal = Journal(Path(args.state_dir) / JOURNAL_FILE)
    try:
        controller.attach_heat_store(JournalHeatStore(journal))
        yield
    finally:
        journal.close()


def _sequence_arg(sp: argparse.ArgumentParser) -> None:
    complete(sp.add_argument("sequence", help="sequence JSON file"))


def _state_dir_arg(sp: argparse.ArgumentParser) -> None:
    state_dir = sp.add_argument(
        "--state-dir",
        dest="state_dir",
        metavar="DIR",
        help="the service's state directory: start from the coils' heat stored there (and store it back)",
    )
    complete(state_dir, shtab.DIRECTORY)


def add_parsers(sub: Any) -> None:
    """Register ``run``, ``validate`` and ``plot`` on the CLI's subparsers."""
    r = add_command(sub, "run", "play a sequence and print its summary")
    _sequence_arg(r)
    rig_arg(r)
    backend_args(r)
    r.add_argument("--json", action="store_true", help="print the summary as JSON (no progress)")
    r.add_argument("--realtime", action="store_true", help="simulator: play at the card's pace (shows progress)")
    r.add_argument(
        "--progress",
        action="store_true",
        help="show progress even when stderr is not a terminal (it shows on a terminal, on the card or in real time)",
    )
    _state_dir_arg(r)
    r.set_defaults(func=cmd_run)

    v = add_command(sub, "validate", "compile and check a sequence; play nothing")
    _sequence_arg(v)
    rig_arg(v)
    v.add_argument("--json", action="store_true", help="print the summary as JSON")
    _state_dir_arg(v)
    v.set_defaults(func=cmd_validate)

    pl = add_command(sub, "plot", "draw the per-coil current waveform")
    _sequence_arg(pl)
    rig_arg(pl)
    complete(pl.add_argument("-o", "--output", required=True, help="PNG file to write"))
    pl.set_defaults(func=cmd_plot)
