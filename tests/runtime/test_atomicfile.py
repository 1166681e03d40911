"""runtime/atomicfile.py: whole files or nothing; never over a non-regular path (D4, S8, S11)."""

from __future__ import annotations

import errno
import gc
import json
import os
import stat

import pytest

import chairpilot.runtime.atomicfile as atomicfile
from chairpilot.runtime.atomicfile import (AtomicFile, OutputError, abort_open_files, check_output_dir,
                                check_output_path, write_bytes_atomic, write_json_atomic,
                                write_text_atomic)
from chairpilot.runtime.errors import ChairpilotError


def _entries(d):
    return sorted(p.name for p in d.iterdir())


def test_writes_the_whole_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "sub" / "out.json"  # the directory is created
    write_json_atomic(p, {"b": 1.5, "a": [1, 2]})
    assert json.loads(p.read_text()) == {"a": [1, 2], "b": 1.5}
    assert p.read_text().index('"a"') < p.read_text().index('"b"')  # sorted keys
    assert _entries(p.parent) == ["out.json"]


def test_a_failure_keeps_the_old_file_and_removes_the_temporary(tmp_path):
    p = tmp_path / "out.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError):
        with AtomicFile(p) as f:
            f.file.write("half of the new")
            assert len(_entries(tmp_path)) == 2  # the temporary file beside the target
            raise RuntimeError("boom")
    assert p.read_text() == "old" and _entries(tmp_path) == ["out.txt"]
    with pytest.raises(ValueError):  # NaN: refused before anything is created
        write_json_atomic(p, {"x": float("nan")})
    assert p.read_text() == "old" and _entries(tmp_path) == ["out.txt"]


def test_temporary_names_are_unique(tmp_path):
    p = tmp_path / "out.txt"
    a, b = AtomicFile(p), AtomicFile(p)  # two writers of one target at once do not collide
    a.file.write("a")
    b.file.write("b")
    assert len(_entries(tmp_path)) == 2
    a.commit()
    b.commit()
    assert p.read_text() == "b" and _entries(tmp_path) == ["out.txt"]
    a.commit()  # idempotent
    assert p.read_text() == "b"


def test_the_file_gets_the_users_umask(tmp_path):
    old = os.umask(0o027)
    try:
        write_text_atomic(tmp_path / "x.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "x.txt").st_mode) == 0o640


def _device(path):
    """A character device node at ``path`` (the numbers of /dev/null), or skip the test."""
    try:
        os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except (PermissionError, AttributeError, OSError) as exc:
        pytest.skip(f"cannot create a device node here ({exc})")


def _make(target, kind, other):
    if kind == "directory":
        target.mkdir()
    elif kind == "fifo":
        os.mkfifo(target)
    elif kind == "device":
        _device(target)
    else:
        target.symlink_to(other)


def _is_still(target, kind):
    mode = os.lstat(target).st_mode
    return {"directory": stat.S_ISDIR, "fifo": stat.S_ISFIFO, "device": stat.S_ISCHR,
            "symlink": stat.S_ISLNK}[kind](mode)


@pytest.mark.parametrize("kind", ["directory", "fifo", "symlink", "device"])
def test_a_non_regular_target_is_never_replaced(tmp_path, kind):
    target = tmp_path / "out.json"
    other = tmp_path / "other.txt"
    other.write_text("keep")
    _make(target, kind, other)
    with pytest.raises(OutputError) as exc:
        write_json_atomic(target, {"x": 1})
    msg = str(exc.value)
    assert msg.startswith(f"{target}: ") and ".tmp" not in msg and "\n" not in msg
    assert isinstance(exc.value, ChairpilotError) and isinstance(exc.value, OSError)
    assert other.read_text() == "keep"
    assert sorted(_entries(tmp_path)) == ["other.txt", "out.json"]
    assert _is_still(target, kind)
    with pytest.raises(OutputError, match="refusing to replace it"):  # the check alone, too
        check_output_path(target, option="--out")
    assert _is_still(target, kind) and other.read_text() == "keep"


@pytest.mark.parametrize("kind", ["directory", "fifo", "symlink", "device"])
def test_a_target_that_appears_while_writing_is_not_replaced(tmp_path, kind):
    """The check is repeated just before the rename."""
    target = tmp_path / "out.json"
    other = tmp_path / "other.txt"
    other.write_text("keep")
    f = AtomicFile(target)
    f.file.write("new")
    _make(target, kind, other)
    with pytest.raises(OutputError, match=f"^{target}: .*refusing to replace it"):
        f.commit()
    assert _is_still(target, kind) and other.read_text() == "keep"
    assert sorted(_entries(tmp_path)) == ["other.txt", "out.json"]


def test_the_option_is_named_with_the_path(tmp_path):
    os.mkfifo(tmp_path / "p")
    with pytest.raises(OutputError) as exc:
        check_output_path(tmp_path / "p", option="--log")
    assert str(exc.value) == (f"--log {tmp_path / 'p'}: is a FIFO (named pipe), not a regular "
                              "file; refusing to replace it")
    assert exc.value.path == str(tmp_path / "p") and exc.value.option == "--log"


def test_an_unwritable_directory_names_the_users_path(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match=f"^{blocker / 'out.json'}: cannot create the file "
                                          rf"\({blocker} is not a directory\)$"):
        write_text_atomic(blocker / "out.json", "x")
    with pytest.raises(OutputError, match=f"{blocker} is not a directory"):  # deeper, too
        check_output_path(blocker / "a" / "b" / "out.json")
    assert check_output_path(tmp_path / "new.json") == tmp_path / "new.json"
    assert _entries(tmp_path) == ["file"]


def test_missing_directories_are_checked_not_created_then_created_by_the_write(tmp_path):
    target = tmp_path / "a" / "b" / "out.json"
    assert check_output_path(target) == target
    assert check_output_dir(tmp_path / "r" / "s") == tmp_path / "r" / "s"
    assert _entries(tmp_path) == []  # the check creates nothing
    write_text_atomic(target, "x")
    assert target.read_text() == "x" and _entries(target.parent) == ["out.json"]


def test_a_read_only_directory_is_refused_before_anything_is_created(tmp_path):
    """Root passes every permission check of the kernel, so a directory with no write bit is
    refused by its mode (the test runs as root here); for other users ``os.access`` says no."""
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for target in (ro / "out.json", ro / "sub" / "out.json"):
            with pytest.raises(OutputError, match=f"^{target}: cannot create the file "
                                                  rf"\({ro} is (read-only|not writable)"):
                check_output_path(target, option=None)
            with pytest.raises(OutputError, match=f"^{target}: cannot create the file"):
                write_text_atomic(target, "x")
        with pytest.raises(OutputError, match=f"^--out {ro}: cannot write in it"):
            check_output_dir(ro, option="--out")
        assert _entries(ro) == []
    finally:
        ro.chmod(0o755)


def test_the_users_access_rights_are_asked_the_kernel(tmp_path, monkeypatch):
    """A user without write permission (``os.access`` false) is refused; as a non-root user
    here, or on a read-only file system, this is what the kernel answers."""
    monkeypatch.setattr(atomicfile.os, "access", lambda path, mode: False)
    with pytest.raises(OutputError, match=f"^{tmp_path / 'x.json'}: cannot create the file "
                                          rf"\({tmp_path} is not writable\)"):
        check_output_path(tmp_path / "x.json")
    assert _entries(tmp_path) == []


def test_directory_outputs(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="is a regular file, not a directory"):
        check_output_dir(tmp_path / "file", option="--out")
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(OutputError, match="is a FIFO"):
        check_output_dir(tmp_path / "fifo")
    (tmp_path / "dir").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "dir")  # writing inside replaces nothing
    assert check_output_dir(tmp_path / "link") == tmp_path / "link"
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    with pytest.raises(OutputError, match="not a directory"):
        check_output_dir(tmp_path / "dangling")
    with pytest.raises(OutputError, match=f"{tmp_path / 'file'} is not a directory"):
        check_output_dir(tmp_path / "file" / "sub")


def test_a_failed_write_names_the_users_path_and_leaves_nothing(tmp_path):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    p = tmp_path / "log.csv"
    p.write_text("old")
    with pytest.raises(OutputError) as exc:
        with AtomicFile(p, newline="") as f:  # streamed, as the CSV log writes
            full = os.open("/dev/full", os.O_WRONLY)
            os.dup2(full, f.file.fileno())  # from now on the disk is full
            os.close(full)
            for _ in range(10_000):
                f.file.write("0.123456789,0.123456789,0.123456789\n")
    assert str(exc.value) == f"{p}: cannot be written (No space left on device)"
    assert p.read_text() == "old" and _entries(tmp_path) == ["log.csv"]


def test_a_failed_flush_at_commit_names_the_users_path(tmp_path, monkeypatch):
    p = tmp_path / "out.json"

    def fsync(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(atomicfile.os, "fsync", fsync)
    with pytest.raises(OutputError, match=f"^{p}: cannot be written \\(Input/output error\\)$"):
        write_json_atomic(p, {"x": 1})
    assert _entries(tmp_path) == []


def test_a_writer_left_open_leaves_no_temporary(tmp_path):
    """An exception between the work and the commit can leave a writer unfinished: the command
    line aborts every open writer at its end, and a dropped writer aborts itself."""
    a = AtomicFile(tmp_path / "a.csv")
    a.file.write("half")
    assert len(_entries(tmp_path)) == 1
    assert abort_open_files() >= 1
    assert _entries(tmp_path) == []
    b = AtomicFile(tmp_path / "b.csv")
    b.file.write("half")
    del b
    gc.collect()
    assert _entries(tmp_path) == []
    c = AtomicFile(tmp_path / "c.csv")
    c.commit()
    assert abort_open_files() == 0 and _entries(tmp_path) == ["c.csv"]


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_streamed_files_get_the_users_umask_too(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        with AtomicFile(tmp_path / "log.csv", newline="") as f:  # as the CSV log writes
            f.file.write("t,v\n")
        (tmp_path / "sub").mkdir()
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "log.csv").st_mode) == mode


def test_bytes_are_written_the_same_way(tmp_path):
    p = tmp_path / "fig.png"
    write_bytes_atomic(p, b"\x89PNG\r\n")
    assert p.read_bytes() == b"\x89PNG\r\n" and _entries(tmp_path) == ["fig.png"]
