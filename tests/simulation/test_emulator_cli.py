"""``chairpilot emulate`` in a subprocess: the pty path comes first on stdout; bad options are
one line and exit status 2."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("serial")

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "chairpilot.cli", "emulate", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_prints_the_pty_path_first_and_serves(tmp_path):
    from chairpilot.hw_io.base import Command
    from chairpilot.hw_io.serial_chair import SerialChair

    link = tmp_path / "chair"
    proc = _cli("--port", str(link), "--duration", "20")
    try:
        first = proc.stdout.readline().strip()
        assert first.startswith("/dev/") and os.path.exists(first)
        assert os.path.realpath(link) == first
        chair = SerialChair(str(link), ts=0.02)
        chair.configure()
        assert chair.watchdog_ms == 100
        chair.activate()
        valid = 0
        for k in range(10):
            valid += chair.read(k * 0.02, 0.02).valid
            chair.write(k * 0.02, 0.02, Command(0.0, 0.0, True))
            time.sleep(0.02)
        chair.close()
        assert valid >= 7
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert not link.exists() and not link.is_symlink()  # cleaned up on SIGTERM


def test_duration_ends_the_emulator():
    proc = _cli("--duration", "0.3", "--watchdog-ms", "0")
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert out.splitlines()[0].startswith("/dev/")
    assert "watchdog 0 ms" in err


@pytest.mark.parametrize("args, needle", [
    (["--watchdog-ms", "-1"], "--watchdog-ms"),
    (["--watchdog-ms", "nan"], "--watchdog-ms"),
    (["--duration", "0"], "--duration"),
    (["--plant", "no/such/model.toml"], "model.toml"),
    (["--seed", "x"], "--seed"),
    (["--bogus"], "--bogus"),
])
def test_bad_options_are_one_line_and_exit_2(args, needle):
    proc = _cli(*args)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err


def test_refuses_to_replace_a_regular_file(tmp_path):
    victim = tmp_path / "precious.txt"
    victim.write_text("keep me")
    proc = _cli("--port", str(victim), "--duration", "1")
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 2 and "not a symlink" in err
    assert victim.read_text() == "keep me"


def test_lockstep_option_advances_per_set_point(tmp_path):
    """``--lockstep``: no frames on its own; each set-point is answered by one frame."""
    from chairpilot.hw_io.protocol import Encoder, FrameParser, SetPoint, encode_frame

    proc = _cli("--lockstep", "--duration", "20")
    try:
        path = proc.stdout.readline().strip()
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        try:
            import tty
            tty.setraw(fd)
            time.sleep(0.2)
            os.set_blocking(fd, False)
            with pytest.raises(BlockingIOError):
                os.read(fd, 4096)  # 0.2 s: a free-running device would have sent 10 frames
            parser, frames = FrameParser(), []
            for k in range(3):
                os.write(fd, encode_frame(SetPoint(0.0, 0.0, enable=False), seq=k))
                end = time.monotonic() + 2.0
                while len(frames) <= k and time.monotonic() < end:
                    try:
                        frames += [f.message for f in parser.feed(os.read(fd, 4096))]
                    except BlockingIOError:
                        time.sleep(0.005)
        finally:
            os.close(fd)
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert [type(f) for f in frames] == [Encoder] * 3
    assert [f.device_time_us for f in frames] == [20_000, 40_000, 60_000]
    assert "lock-step" in err
