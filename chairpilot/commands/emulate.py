"""``chairpilot emulate``: serve the simulated chair on a pty, behind chairpilot's serial
protocol (``--device serial``, the default) or as a WHILL Model CR (``--device whill``)."""

from __future__ import annotations

import math
import signal
import sys

from chairpilot.hw_io.backends import pty_emulated
from chairpilot.hw_io.errors import HardwareError
from chairpilot.simulation.emulators.serial import _check_watchdog_ms
from chairpilot.simulation.encoder_faults import parse_encoder_faults

from . import add_command

__all__ = ["EMULATORS", "command_emulate", "register"]


def command_emulate(args) -> int:
    """``chairpilot emulate [--device serial|whill] [--port LINK] [--plant M.toml] [--seed N]
    [--duration S] [--lockstep]`` (serial: ``[--watchdog-ms MS]``; whill: ``[--powered]
    [--old-firmware] [--command-timeout-ms MS] [--error-code N]``; both ``[--fault KIND@S ...]``): print
    the pty path on the first line of stdout, then serve."""
    from chairpilot.runtime.model import load_model

    duration = args.duration
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise HardwareError(f"--duration {duration!r}: expected a positive number of seconds")
    device = getattr(args, "device", "serial")
    _check_device_options(args, device)
    model = load_model(args.plant)
    emu, what = EMULATORS[device](args, model)
    previous = signal.signal(signal.SIGTERM, lambda *_: emu._stop.set())
    try:
        emu.start()
        print(emu.path, flush=True)
        where = f" (symlink {emu.link})" if emu.link is not None else ""
        print(f"chairpilot emulate: serving {what} on {emu.path}{where}; Ctrl-C to stop",
              file=sys.stderr, flush=True)
        emu.wait(duration)
    finally:
        emu.stop()
        signal.signal(signal.SIGTERM, previous)
    if emu.error is not None:
        raise HardwareError(f"emulator stopped: {emu.error.__class__.__name__}: {emu.error}")
    return 0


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


def register(sub) -> None:
    s = add_command(sub, "emulate", command_emulate,
                    help="serve the simulated chair on a pty (chairpilot's serial protocol, or "
                    "a WHILL Model CR)")
    s.add_argument("--device", choices=pty_emulated(), default="serial",
                   help="what the pty speaks: chairpilot's serial protocol (default) or the "
                   "WHILL Model CR's")
    s.add_argument("--port", default=None, metavar="PTY",
                   help="path of a symlink to create for the pseudo-terminal (optional)")
    s.add_argument("--plant", help="model file of the TRUE chair (default: the paper's chair)")
    s.add_argument("--watchdog-ms", type=float, default=None,
                   help="serial: command watchdog the device reports [ms] (0 = disabled; "
                   "default 100)")
    s.add_argument("--seed", type=int, default=0, help="seed of the simulated chair")
    s.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds (default: until Ctrl-C)")
    s.add_argument("--lockstep", action="store_true",
                   help="test/emulation mode: advance the chair one period per received "
                   "set-point instead of free-running in real time (real firmware free-runs)")
    s.add_argument("--powered", action="store_true",
                   help="whill: start powered on (default: off until the host's SetPower)")
    s.add_argument("--old-firmware", action="store_true",
                   help="whill: data set 1 without the time stamp (length 30)")
    s.add_argument("--command-timeout-ms", type=float, default=None,
                   help="whill: stop the chair without a set-point for this long [ms] "
                   "(default 200)")
    s.add_argument("--error-code", type=int, default=None,
                   help="whill: the code an 'error' fault reports (default 0x11 = 17)")
    s.add_argument("--fault", action="append", default=[], metavar="KIND@SECONDS",
                   help="inject a fault at that time since start (repeatable): "
                   "encoder_freeze, encoder_glitch, swapped_encoders; whill also error, "
                   "power_off, silence, slow, speed")
