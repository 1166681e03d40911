"""The device emulators served on a pty (``chairpilot emulate``).

The simulated chair behind chairpilot's serial protocol (``--device serial``,
:mod:`chairpilot.simulation.emulators.serial`) or a simulated WHILL Model CR (``--device
whill``, :mod:`chairpilot.simulation.emulators.whill`): :func:`open_emulator` builds it from the
command's parsed options (``chairpilot emulate --help``) and says in one line what it serves;
:func:`serve` runs it until the duration is over, Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import math
import signal
from collections.abc import Callable
from typing import Any

from chairpilot.hw_io.backends import pty_emulated
from chairpilot.hw_io.errors import HardwareError
from chairpilot.simulation.emulators.serial import _check_watchdog_ms
from chairpilot.simulation.encoder_faults import parse_encoder_faults

__all__ = ["EMULATORS", "pty_emulated", "open_emulator", "serve"]


def open_emulator(args: Any) -> tuple[Any, str]:
    """The emulator of ``--device`` (not started) and its one-line description; one line on a
    refused option."""
    from chairpilot.runtime.model import load_model

    duration = args.duration
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise HardwareError(f"--duration {duration!r}: expected a positive number of seconds")
    device = getattr(args, "device", "serial")
    _check_device_options(args, device)
    model = load_model(args.plant)
    return EMULATORS[device](args, model)


def serve(emu: Any, duration: float | None, *, on_ready: Callable[[Any], None]) -> None:
    """Start ``emu``, call ``on_ready(emu)`` (its ``path`` is served), serve until
    ``duration`` [s] (None: until Ctrl-C) or SIGTERM, stop it; an emulator that stopped on an
    error raises :class:`HardwareError`."""
    previous = signal.signal(signal.SIGTERM, lambda *_: emu._stop.set())
    try:
        emu.start()
        on_ready(emu)
        emu.wait(duration)
    finally:
        emu.stop()
        signal.signal(signal.SIGTERM, previous)
    if emu.error is not None:
        raise HardwareError(f"emulator stopped: {emu.error.__class__.__name__}: {emu.error}")


#: the options of one device only, by device
_DEVICE_ONLY = {"serial": (("watchdog_ms", "--watchdog-ms"),),
                "whill": (("powered", "--powered"), ("old_firmware", "--old-firmware"),
                          ("command_timeout_ms", "--command-timeout-ms"),
                          ("error_code", "--error-code"))}


def _check_device_options(args, device: str) -> None:
    """Refuse an option of another device (one line)."""
    for other, options in _DEVICE_ONLY.items():
        if other == device:
            continue
        for attr, opt in options:
            if getattr(args, attr, None) not in (None, False, []):
                raise HardwareError(f"{opt} is not an option of --device {device}")


def _serial_emulator(args, model):
    """The simulated chair behind chairpilot's serial protocol and its one-line description."""
    from chairpilot.simulation.emulators import emulator_class

    watchdog_ms = _check_watchdog_ms(100.0 if args.watchdog_ms is None else args.watchdog_ms)
    lockstep = bool(getattr(args, "lockstep", False))
    faults = parse_encoder_faults(getattr(args, "fault", None) or ())
    emu = emulator_class("serial").from_model(model, seed=args.seed, watchdog_ms=watchdog_ms,
                                              watchdog_fixed=watchdog_ms == 0, link=args.port,
                                              lockstep=lockstep, faults=faults)
    what = (f"the simulated chair, ts {model.ts * 1e3:g} ms, watchdog {watchdog_ms} ms"
            + (", lock-step (one period per set-point; a test mode)" if lockstep else "")
            + "".join(f", {k} at {t:g} s" for k, t in faults))
    return emu, what


def _whill_emulator(args, model):
    """The simulated WHILL Model CR (chairpilot.simulation.emulators.whill) and its one-line description."""
    from chairpilot.simulation.emulators import emulator_class
    from chairpilot.simulation.emulators.whill import parse_device_faults

    faults = parse_device_faults(args.fault or ())
    timeout_ms = 200.0 if args.command_timeout_ms is None else args.command_timeout_ms
    if not (math.isfinite(timeout_ms) and 10 <= timeout_ms <= 60000):
        raise HardwareError(f"--command-timeout-ms {timeout_ms!r}: expected 10 to 60000 ms")
    code = 0x11 if args.error_code is None else args.error_code
    if not 1 <= code <= 255:
        raise HardwareError(f"--error-code {code!r}: expected 1 to 255 (0 means no error)")
    emu = emulator_class("whill").from_model(
        model, seed=args.seed, link=args.port, powered=bool(args.powered),
        old_firmware=bool(args.old_firmware), command_timeout_s=timeout_ms * 1e-3,
        error_code=code, faults=faults, lockstep=bool(args.lockstep))
    what = (f"a simulated WHILL Model CR ({'on' if args.powered else 'off'} until SetPower, "
            f"command timeout {timeout_ms:g} ms"
            + (", old firmware" if args.old_firmware else "")
            + (", lock-step (one stream interval per set-point; a test mode)"
               if args.lockstep else "")
            + "".join(f", {k} at {t:g} s" for k, t in faults) + ")")
    return emu, what


#: the device emulators ``--device`` serves (the registry's pty devices), with their options
EMULATORS = {"serial": _serial_emulator, "whill": _whill_emulator}
