"""``chairpilot emulate``: serve the simulated chair on a pty, behind chairpilot's serial
protocol (``--device serial``, the default) or as a WHILL Model CR (``--device whill``); the
emulators are built and served by :mod:`chairpilot.workflow.emulation`."""

from __future__ import annotations

import sys

from chairpilot.workflow.emulation import EMULATORS, open_emulator, pty_emulated, serve

from . import add_command

__all__ = ["EMULATORS", "command_emulate", "register"]


def command_emulate(args) -> int:
    """``chairpilot emulate [--device serial|whill] [--port LINK] [--plant M.toml] [--seed N]
    [--duration S] [--lockstep]`` (serial: ``[--watchdog-ms MS]``; whill: ``[--powered]
    [--old-firmware] [--command-timeout-ms MS] [--error-code N]``; both ``[--fault KIND@S ...]``): print
    the pty path on the first line of stdout, then serve."""
    emu, what = open_emulator(args)

    def ready(emu) -> None:
        print(emu.path, flush=True)
        where = f" (symlink {emu.link})" if emu.link is not None else ""
        print(f"chairpilot emulate: serving {what} on {emu.path}{where}; Ctrl-C to stop",
              file=sys.stderr, flush=True)

    serve(emu, args.duration, on_ready=ready)
    return 0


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
