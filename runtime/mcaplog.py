"""The run log as MCAP that Foxglove and PlotJuggler open, written with the standard library.

``simulate|run --log run.mcap`` (:func:`open_log` picks the writer by the suffix) streams the
same rows as the CSV log (docs/log.md) into an MCAP file (https://mcap.dev/spec), JSON messages
with Foxglove's schemas (jsonschema encoding):

=================  ====================  ==================================================
topic              schema                content
=================  ====================  ==================================================
``/log``           ``chairpilot.LogRow`` one message per period: every column of the log
                                         (booleans as 0/1, a non-finite number as null)
``/pose/true``     foxglove.PoseInFrame  the chair's true pose (simulated runs: ``x_true``)
``/pose/estimated`` foxglove.PoseInFrame the odometry's pose (``x, y, theta``)
``/scene``         foxglove.SceneUpdate  the path and the door frame (once, at the start) and
                                         the chair's footprint at its pose (true, else
                                         estimated) every ``scene_every`` periods
=================  ====================  ==================================================

Every pose is in the frame ``world`` (the path's frame), z = 0, the heading as a rotation about
z. Log time and publish time are the loop time ``t`` [ns] (the file starts at 0).

The file: magic, Header, the Schema and Channel records, then Chunk records (uncompressed, with
the CRC of their records) each followed by its MessageIndex records, DataEnd (with the CRC of
the data section), and a summary (Schema, Channel, Statistics and ChunkIndex records, their
SummaryOffsets) so that a reader seeks instead of scanning; the Footer carries the summary's
CRC. Like :class:`chairpilot.runtime.log.CsvLog` it is written to a temporary file and moved into place on
:meth:`McapLog.close` (nothing half-written); :meth:`McapLog.finish` closes a run ended by a
signal or an exception with the rows written so far (S11).
A file a write of which failed is never finished (part of a record may have reached it):
:meth:`McapLog.close` removes it and raises.

:func:`open_log` hands the writer to a logger process where the platform has one
(:class:`chairpilot.runtime.logproc.ProcessLog`: the loop only copies each period's numbers
into shared memory, the logger process runs :class:`McapLog` on them, same bytes).

The hot path formats one JSON object with a precomputed template (``%.17g`` of the numbers:
17 significant digits give back every float exactly, and format 1.5 times faster than ``repr``)
and packs the record headers with :mod:`struct`; the rare row with a non-finite number takes
the slow path that writes it as null.

:func:`read_mcap_log` reads the ``/log`` channel of such a file back into columns (as
:func:`chairpilot.runtime.log.read_log` reads a CSV log) for ``chairpilot plot``.
"""

from __future__ import annotations

import errno
import json
import math
import operator
import struct
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .atomicfile import AtomicFile, OutputError
from .log import CsvLog, LogError, _LogLifecycle
from .logproc import ProcessLog, process_log_available
from .version import __version__

__all__ = ["MAGIC", "McapLog", "open_log", "read_mcap_log", "POSE_IN_FRAME_SCHEMA",
           "SCENE_UPDATE_SCHEMA", "LOG_TOPIC", "POSE_TOPICS", "SCENE_TOPIC", "WORLD_FRAME"]

MAGIC = b"\x89MCAP0\r\n"
LOG_TOPIC = "/log"
SCENE_TOPIC = "/scene"
WORLD_FRAME = "world"
#: topic -> the (x, y, theta) columns it shows
POSE_TOPICS = {"/pose/true": ("x_true", "y_true", "theta_true"),
               "/pose/estimated": ("x", "y", "theta")}
_CHUNK_BYTES = 1 << 18  # a chunk holds about 250 kB of records (some 200 periods)

# opcodes (MCAP specification)
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_MESSAGE_INDEX, _CHUNK_INDEX, _STATISTICS, _SUMMARY_OFFSET, _DATA_END = (0x07, 0x08, 0x0B,
                                                                         0x0E, 0x0F)
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish time
_MSG_FIXED = 22  # the message record's fixed fields (channel .. publish time)


def _obj(title: str, props: dict, required: Sequence[str] | None = None) -> dict:
    return {"title": title, "type": "object", "properties": props,
            "required": list(props if required is None else required)}


_NUM = {"type": "number"}
_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VEC3 = _obj("foxglove.Vector3", {"x": _NUM, "y": _NUM, "z": _NUM})
_QUAT = _obj("foxglove.Quaternion", {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
_POSE = _obj("foxglove.Pose", {"position": _VEC3, "orientation": _QUAT})
_COLOR = _obj("foxglove.Color", {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})
_LINE = _obj("foxglove.LinePrimitive", {
    "type": {"title": "foxglove.LineType", "oneOf": [
        {"title": "LINE_STRIP", "const": 0}, {"title": "LINE_LOOP", "const": 1},
        {"title": "LINE_LIST", "const": 2}]},
    "pose": _POSE, "thickness": _NUM, "scale_invariant": {"type": "boolean"},
    "points": {"type": "array", "items": _obj("foxglove.Point3",
                                              {"x": _NUM, "y": _NUM, "z": _NUM})},
    "color": _COLOR, "colors": {"type": "array", "items": _COLOR},
    "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}})
_ANY_ARRAY = {"type": "array"}
#: foxglove.PoseInFrame, jsonschema encoding (Foxglove's schema, its required fields)
POSE_IN_FRAME_SCHEMA = _obj("foxglove.PoseInFrame", {"timestamp": _TIME,
                                                     "frame_id": {"type": "string"},
                                                     "pose": _POSE})
#: foxglove.SceneUpdate, jsonschema encoding: the entity fields Foxglove requires; of the
#: primitives, the lines this log draws (the others are left as plain arrays)
SCENE_UPDATE_SCHEMA = _obj("foxglove.SceneUpdate", {
    "deletions": _ANY_ARRAY,
    "entities": {"type": "array", "items": _obj("foxglove.SceneEntity", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": {"type": "object", "title": "duration",
                     "properties": {"sec": {"type": "integer"},
                                    "nsec": {"type": "integer", "minimum": 0,
                                             "maximum": 999999999}}},
        "frame_locked": {"type": "boolean"}, "metadata": _ANY_ARRAY, "arrows": _ANY_ARRAY,
        "cubes": _ANY_ARRAY, "spheres": _ANY_ARRAY, "cylinders": _ANY_ARRAY,
        "lines": {"type": "array", "items": _LINE}, "triangles": _ANY_ARRAY,
        "texts": _ANY_ARRAY, "models": _ANY_ARRAY})}})


def _string(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _schema(sid: int, name: str, schema: dict) -> bytes:
    data = json.dumps(schema, separators=(",", ":")).encode()
    return _record(_SCHEMA, struct.pack("<H", sid) + _string(name) + _string("jsonschema")
                   + struct.pack("<I", len(data)) + data)


def _channel(cid: int, sid: int, topic: str) -> bytes:
    return _record(_CHANNEL, struct.pack("<HH", cid, sid) + _string(topic) + _string("json")
                   + struct.pack("<I", 0))


def _log_schema(fields: Sequence[str], kinds: dict[str, str]) -> dict:
    props = {f: ({"type": "string"} if kinds.get(f) == "s" else {"type": ["number", "null"]})
             for f in fields}
    return {"title": "chairpilot.LogRow", "description": "one period of the run log "
            "(docs/log.md)", "type": "object", "properties": props}


def _kind(x: Any) -> str:
    """"b" bool, "i" integer, "s" text, "n" any other number."""
    if isinstance(x, bool):
        return "b"
    if isinstance(x, (int, np.integer)):
        return "i"
    if isinstance(x, str):
        return "s"
    return "n"


def _json_value(x: Any) -> str:
    """One value of the slow path: null for a non-finite number or None."""
    if isinstance(x, bool):
        return "1" if x else "0"
    if isinstance(x, str):
        return json.dumps(x)
    if x is None:
        return "null"
    try:
        f = float(x)
    except (TypeError, ValueError):
        return json.dumps(str(x))
    if not math.isfinite(f):
        return "null"
    return repr(int(x)) if isinstance(x, (int, np.integer)) else "%.17g" % f


#: a foxglove.PoseInFrame message: sec, nsec, x, y and the quaternion's z, w
_POSE_TEMPLATE = ('{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"world","pose":{"position":'
                  '{"x":%.17g,"y":%.17g,"z":0.0},"orientation":{"x":0.0,"y":0.0,"z":%.17g,'
                  '"w":%.17g}}}')


def _line_entity(ns: int, ident: str, points: np.ndarray, *, loop: bool, color: tuple,
                 thickness: float, pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> dict:
    sec, nsec = divmod(ns, 1_000_000_000)
    h = 0.5 * pose[2]
    return {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": WORLD_FRAME, "id": ident,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
            "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "triangles": [],
            "texts": [], "models": [],
            "lines": [{"type": 1 if loop else 0,
                       "pose": {"position": {"x": pose[0], "y": pose[1], "z": 0.0},
                                "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(h),
                                                "w": math.cos(h)}},
                       "thickness": thickness, "scale_invariant": False,
                       "points": [{"x": float(px), "y": float(py), "z": 0.0}
                                  for px, py in points],
                       "color": dict(zip("rgba", color)), "colors": [], "indices": []}]}


class McapLog(_LogLifecycle):
    """Streaming MCAP writer of step records (the interface of :class:`chairpilot.runtime.log.CsvLog`).

    Parameters
    ----------
    path : target file
    fields : column names (the record's fields, in order)
    scene : the run's trajectory (:class:`chairpilot.runtime.trajectory.Trajectory`), optional: its path,
        door frame and footprint are drawn on ``/scene``
    scene_every : periods between two footprint updates on ``/scene`` (>= 1)
    """

    def __init__(self, path: str | Path, fields: Sequence[str], *, scene: Any = None,
                 scene_every: int = 5):
        self.path = Path(path)
        self.fields = tuple(fields)
        self.rows = 0
        self._scene = scene
        self._scene_every = max(1, int(scene_every))
        self._t = self.fields.index("t") if "t" in self.fields else None
        self._poses = [(topic, tuple(self.fields.index(c) for c in cols))
                       for topic, cols in POSE_TOPICS.items()
                       if all(c in self.fields for c in cols)]
        self._foot = None if scene is None else next((idx for topic, idx in self._poses
                           if topic in ("/pose/true", "/pose/estimated")), None)
        try:
            self._out = AtomicFile(self.path, binary=True)
        except OutputError as exc:
            raise LogError(str(exc)) from None
        self._f = self._out.file
        self._pos = 0
        self._crc = 0
        self._chunk = bytearray()
        self._index: list[list[int]] = []  # per channel id: time, offset, time, offset, ...
        self._chunk_start = self._chunk_end = 0  # [ns] the open chunk's first and last message
        self._chunk_indexes: list[bytes] = []
        self._counts: list[int] = []  # messages per channel id
        self._first: int | None = None
        self._last = 0
        self._template: str | None = None
        self._summary_head = b""
        self._channels: dict[str, int] = {}
        self._closed = False
        self._broken = False  # a write to the file failed: it cannot be finished
        self._emit(MAGIC + _record(_HEADER, _string("") + _string(f"chairpilot {__version__}")))

    # ------------------------------------------------------------------ the file
    def _emit(self, data: bytes) -> None:
        try:
            self._f.write(data)
        except OSError:
            self._broken = True  # part of a record may have reached the file
            raise
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def _start(self, record: Sequence) -> None:
        """Schemas and channels (from the first record's types) and the static scene."""
        kinds = {f: _kind(x) for f, x in zip(self.fields, record)}
        self._kinds = kinds
        heads = [_schema(1, "chairpilot.LogRow", _log_schema(self.fields, kinds)),
                 _schema(2, "foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA),
                 _schema(3, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA)]
        topics = [(LOG_TOPIC, 1)] + [(t, 2) for t, _ in self._poses]
        if self._scene is not None:
            topics.append((SCENE_TOPIC, 3))
        for cid, (topic, sid) in enumerate(topics, start=1):
            self._channels[topic] = cid
            heads.append(_channel(cid, sid, topic))
        self._index = [[] for _ in range(len(topics) + 1)]
        self._counts = [0] * (len(topics) + 1)
        self._pose_channels = [(self._channels[t], operator.itemgetter(*idx))
                               for t, idx in self._poses]
        self._summary_head = b"".join(heads)
        self._schema_len = sum(len(h) for h in heads[:3])
        self._emit(self._summary_head)
        num = [i for i, f in enumerate(self.fields) if kinds[f] != "s"]
        txt = [i for i, f in enumerate(self.fields) if kinds[f] == "s"]
        self._num = num
        self._numbers = (operator.itemgetter(*num) if len(num) > 1
                         else (lambda r: tuple(r[i] for i in num)))
        self._txt_keys = [(i, ',"%s":' % self.fields[i]) for i in txt]
        self._template = "{" + ",".join(
            '"%s":%s' % (self.fields[i], "%.17g" if kinds[self.fields[i]] == "n" else "%d")
            for i in num)
        # the letter n of the keys: a value with an n (nan, inf, a numpy scalar's repr) adds one
        self._n_keys = self._template.count("n")
        self._strings: dict[str, str] = {}

    def _add(self, cid: int, ns: int, data: bytes) -> None:
        if not self._chunk:
            self._chunk_start = ns
        self._chunk_end = ns
        chunk = self._chunk
        seq = self._counts[cid]
        self._counts[cid] = seq + 1
        self._index[cid] += (ns, len(chunk))
        chunk += _MSG_HEAD.pack(_MESSAGE, _MSG_FIXED + len(data), cid, seq, ns, ns)
        chunk += data

    def _flush_chunk(self) -> None:
        if not self._chunk:
            return
        records = bytes(self._chunk)
        start = self._pos
        body = (struct.pack("<QQQI", self._chunk_start, self._chunk_end, len(records),
                            zlib.crc32(records)) + _string("")
                + struct.pack("<Q", len(records)) + records)
        chunk = _record(_CHUNK, body)
        self._emit(chunk)
        index_start = self._pos
        offsets = []
        for cid, entries in enumerate(self._index):
            if not entries:
                continue
            offsets.append((cid, self._pos))
            self._emit(_record(_MESSAGE_INDEX, struct.pack("<HI", cid, 8 * len(entries))
                               + struct.pack("<%dQ" % len(entries), *entries)))
        index_len = self._pos - index_start
        self._chunk_indexes.append(_record(_CHUNK_INDEX, struct.pack(
            "<QQQQI", self._chunk_start, self._chunk_end, start, len(chunk), 10 * len(offsets))
            + b"".join(struct.pack("<HQ", c, o) for c, o in offsets)
            + struct.pack("<Q", index_len) + _string("")
            + struct.pack("<QQ", len(records), len(records))))
        self._chunk = bytearray()
        self._index = [[] for _ in self._index]

    def _finish_file(self) -> None:
        """Close the last chunk, write DataEnd, the summary and the footer (once)."""
        if self._closed:
            return
        self._closed = True
        if self._template is None:  # no row: the schemas of the fields alone
            self._start(tuple(0.0 for _ in self.fields))
        self._flush_chunk()
        self._emit(_record(_DATA_END, struct.pack("<I", self._crc)))
        summary_start = self._pos
        groups = []
        head = self._summary_head
        groups.append((_SCHEMA, self._pos, self._schema_len))
        groups.append((_CHANNEL, self._pos + self._schema_len, len(head) - self._schema_len))
        summary = bytearray(head)
        counts = [(c, n) for c, n in enumerate(self._counts) if c > 0]
        stats = _record(_STATISTICS, struct.pack(
            "<QHIIIIQQI", sum(self._counts), 3, len(self._channels), 0, 0,
            len(self._chunk_indexes), self._first or 0, self._last, 10 * len(counts))
            + b"".join(struct.pack("<HQ", c, n) for c, n in counts))
        groups.append((_STATISTICS, summary_start + len(summary), len(stats)))
        summary += stats
        if self._chunk_indexes:
            ci = b"".join(self._chunk_indexes)
            groups.append((_CHUNK_INDEX, summary_start + len(summary), len(ci)))
            summary += ci
        offset_start = summary_start + len(summary)
        for op, start, length in groups:
            summary += _record(_SUMMARY_OFFSET, struct.pack("<BQQ", op, start, length))
        footer_fields = struct.pack("<QQ", summary_start, offset_start)
        footer_head = struct.pack("<BQ", _FOOTER, 20)
        crc = zlib.crc32(bytes(summary) + footer_head + footer_fields)
        self._emit(bytes(summary) + footer_head + footer_fields + struct.pack("<I", crc)
                   + MAGIC)

    # ------------------------------------------------------------------ the interface
    def write(self, record: Sequence) -> None:
        """Append one record (a sequence in the order of ``fields``): one period."""
        if self._template is None:
            self._start(record)
        t = record[self._t] if self._t is not None else self.rows
        ns = int(t * 1e9 + 0.5) if 0.0 <= t < 1.8e10 else self._last  # NaN fails the test
        if self._first is None:
            self._first = ns
            if self._scene is not None:
                self._static_scene(ns)
        if ns > self._last:
            self._last = ns
        data = self._row(record)
        chunk, index, counts = self._chunk, self._index, self._counts
        if not chunk:
            self._chunk_start = ns
        self._chunk_end = ns
        index[1] += (ns, len(chunk))  # the /log message (channel 1), inline: hot path
        chunk += _MSG_HEAD.pack(_MESSAGE, _MSG_FIXED + len(data), 1, counts[1], ns, ns)
        chunk += data
        counts[1] += 1
        sec, nsec = divmod(ns, 1_000_000_000)
        for cid, pose in self._pose_channels:
            x, y, th = pose(record)
            try:
                finite = x - x == 0.0 and y - y == 0.0 and th - th == 0.0  # NaN, inf are not
            except TypeError:  # not a number: no pose message
                finite = False
            if finite:
                h = 0.5 * th
                data = (_POSE_TEMPLATE % (sec, nsec, x, y, math.sin(h), math.cos(h))).encode()
                index[cid] += (ns, len(chunk))
                chunk += _MSG_HEAD.pack(_MESSAGE, _MSG_FIXED + len(data), cid, counts[cid], ns,
                                        ns)
                chunk += data
                counts[cid] += 1
        if self._foot is not None and self.rows % self._scene_every == 0:
            self._footprint(ns, record)
        self.rows += 1
        if len(chunk) >= _CHUNK_BYTES:
            self._flush_chunk()

    def _row(self, record: Sequence) -> bytes:
        """The /log message of a record: the template, or the slow path for odd values."""
        try:
            s = self._template % self._numbers(record)  # type: ignore[operator]
            fast = s.count("n") == self._n_keys  # a float's %g has no n, nan and inf do
        except (TypeError, ValueError, OverflowError):  # %d of a non-finite or odd value
            fast = False
        if not fast:
            s = "{" + ",".join('"%s":%s' % (self.fields[i], _json_value(record[i]))
                               for i in self._num)
        strings = self._strings
        for i, key in self._txt_keys:
            x = record[i]
            js = strings.get(x)
            if js is None:
                js = strings.setdefault(x, json.dumps(x))
            s += key + js
        return (s + "}").encode()

    def _static_scene(self, ns: int) -> None:
        sc = self._scene
        ents = [_line_entity(ns, "path", np.asarray(sc.path_xy, dtype=float), loop=False,
                             color=(0.2, 0.5, 1.0, 1.0), thickness=0.03)]
        door = getattr(sc, "door", None)
        if door is not None:
            from .metrics import door_segments

            for k, seg in enumerate(door_segments(door)):
                ents.append(_line_entity(ns, f"door_{k}", seg, loop=False,
                                         color=(0.9, 0.2, 0.2, 1.0), thickness=0.05))
        self._add(self._channels[SCENE_TOPIC], ns, json.dumps(
            {"deletions": [], "entities": ents}, separators=(",", ":")).encode())
        foot = getattr(sc, "footprint", None)
        self._scene_channel = self._channels[SCENE_TOPIC]
        self._foot_template = None
        if foot is not None:
            ent = _line_entity(0, "footprint", np.asarray(foot.corners_body(), dtype=float),
                               loop=True, color=(1.0, 0.7, 0.1, 1.0), thickness=0.02)
            ent["timestamp"] = {"sec": "%d", "nsec": "%d"}
            ent["lines"][0]["pose"] = {"position": {"x": "%.17g", "y": "%.17g", "z": 0.0},
                                       "orientation": {"x": 0.0, "y": 0.0, "z": "%.17g",
                                                       "w": "%.17g"}}
            text = json.dumps({"deletions": [], "entities": [ent]}, separators=(",", ":"))
            for f in ("%d", "%.17g"):
                text = text.replace(f'"{f}"', f)  # the placeholders unquoted
            self._foot_template = text

    def _footprint(self, ns: int, record: Sequence) -> None:
        """The footprint entity at the pose: a template of the whole message (built once)."""
        ix, iy, ith = self._foot  # type: ignore[misc]
        x, y, th = record[ix], record[iy], record[ith]
        if self._foot_template is None or not (math.isfinite(x) and math.isfinite(y)
                                               and math.isfinite(th)):
            return
        sec, nsec = divmod(ns, 1_000_000_000)
        h = 0.5 * th
        self._add(self._scene_channel, ns, (self._foot_template % (
            sec, nsec, float(x), float(y), math.sin(h), math.cos(h))).encode())

    def close(self) -> None:
        """Finish the file (summary, footer, fsync) and move it into place (idempotent).

        Raises
        ------
        LogError
            the log cannot be written or moved into place (the partial log is removed).
        """
        try:
            if self._broken:
                raise OSError(errno.EIO, "a write failed before")
            self._finish_file()
            self._out.commit()
        except OutputError as exc:
            self._out.abort()
            raise LogError(str(exc)) from None
        except OSError as exc:
            self._out.abort()
            raise LogError(f"{self.path}: cannot be written ({exc.strerror})") from None

    def abort(self) -> None:
        """Drop the partial log (the target path is left untouched)."""
        self._out.abort()


def open_log(path: str | Path, fields: Sequence[str], *, scene: Any = None,
             live: bool = False, process: bool | None = None,
             when_full: Literal["drop", "wait"] = "drop") -> CsvLog | McapLog | ProcessLog:
    """The run log at ``path``: for a ``.mcap`` file (``scene``: the run's trajectory, drawn on
    ``/scene``) an MCAP log, else :class:`chairpilot.runtime.log.CsvLog` (``live``: in place
    from its first row and written through every period, see there; an MCAP file needs its
    summary at the end and is always moved into place when closed).

    The MCAP log is written by a logger process (:class:`chairpilot.runtime.logproc.ProcessLog`
    running :class:`McapLog`: the loop only copies each period's numbers into shared memory;
    ``when_full``: what the loop does when the logger lags a ring's length behind, see there)
    where the platform has one (``process=None``), else (or with ``process=False``) by
    :class:`McapLog` in this process; the two write the same bytes."""
    if Path(path).suffix.lower() == ".mcap":
        if process is None:
            process = process_log_available()
        if process:
            return ProcessLog(path, fields, writer=f"{__name__}:McapLog",
                              options={"scene": scene}, when_full=when_full)
        return McapLog(path, fields, scene=scene)
    return CsvLog(path, fields, live=live)


# --------------------------------------------------------------------------- reading

class _Records:
    """Iterate the (opcode, body) records of an MCAP byte string, chunks opened."""

    def __init__(self, data: bytes, source: Path):
        self.data, self.source = data, source

    def fail(self, what: str) -> LogError:
        return LogError(f"{self.source}: not a readable MCAP log ({what})")

    def records(self, data: bytes, start: int, end: int):
        pos = start
        while pos < end:
            if pos + 9 > end:
                raise self.fail(f"truncated record at byte {pos}")
            op, length = struct.unpack_from("<BQ", data, pos)
            body_start = pos + 9
            if body_start + length > end:
                raise self.fail(f"truncated record at byte {pos}")
            if op == _CHUNK:
                yield from self._chunk(data, body_start, body_start + length)
            else:
                yield op, data[body_start:body_start + length]
            pos = body_start + length
            if op == _DATA_END:
                return

    def _chunk(self, data: bytes, start: int, end: int):
        (clen,) = struct.unpack_from("<I", data, start + 28)
        compression = data[start + 32:start + 32 + clen].decode()
        if compression:
            raise self.fail(f"a chunk compressed with {compression!r}; chairpilot writes "
                            "uncompressed chunks")
        rstart = start + 32 + clen + 8
        yield from self.records(data, rstart, end)


def _unstring(b: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", b, pos)
    return b[pos + 4:pos + 4 + n].decode(), pos + 4 + n


def read_mcap_log(path: str | Path) -> dict[str, np.ndarray]:
    """Read the ``/log`` channel of an MCAP run log (:class:`McapLog`) into columns.

    Returns
    -------
    dict column name -> ndarray, as :func:`chairpilot.runtime.log.read_log`: float for numeric columns
    (null becomes NaN), str for the text columns.

    Raises
    ------
    LogError
        a missing or unreadable file, not MCAP, truncated, or without a ``/log`` channel.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise LogError(f"{p}: log file not found") from None
    except OSError as exc:
        raise LogError(f"{p}: cannot read the log ({exc.__class__.__name__})") from None
    rec = _Records(data, p)
    if not data.startswith(MAGIC):
        raise rec.fail("it does not start with the MCAP magic")
    fields, rows = _log_rows(rec, data)
    return {name: _column([r.get(name) for r in rows]) for name in fields}


def _log_rows(rec: _Records, data: bytes) -> tuple[list[str], list[dict]]:
    """The column names and the decoded messages of the ``/log`` channel."""
    log_channels: set[int] = set()
    fields: list[str] | None = None
    rows: list[dict] = []
    schemas: dict[int, bytes] = {}
    for op, body in rec.records(data, len(MAGIC), len(data)):
        if op == _MESSAGE:
            (cid,) = struct.unpack_from("<H", body, 0)
            if cid in log_channels:
                try:
                    rows.append(json.loads(body[_MSG_FIXED:]))
                except ValueError:
                    raise rec.fail(f"message {len(rows) + 1} of {LOG_TOPIC} is not JSON") \
                        from None
        elif op == _SCHEMA:
            schemas[struct.unpack_from("<H", body, 0)[0]] = body
        elif op == _CHANNEL:
            cid, sid = struct.unpack_from("<HH", body, 0)
            if _unstring(body, 4)[0] == LOG_TOPIC:
                log_channels.add(cid)
                fields = fields or (_schema_fields(schemas[sid]) if sid in schemas else None)
    if not log_channels:
        raise rec.fail(f"no {LOG_TOPIC} channel: not a chairpilot run log")
    return fields or (list(rows[0]) if rows else []), rows


def _column(col: list) -> np.ndarray:
    if any(isinstance(x, str) for x in col):
        return np.array(["" if x is None else str(x) for x in col], dtype=str)
    return np.array([np.nan if x is None else float(x) for x in col], dtype=float)


def _schema_fields(body: bytes) -> list[str] | None:
    """The column order of a chairpilot.LogRow schema record (None if it is not one)."""
    try:
        _, pos = _unstring(body, 2)
        _, pos = _unstring(body, pos)
        (n,) = struct.unpack_from("<I", body, pos)
        schema = json.loads(body[pos + 4:pos + 4 + n])
        return list(schema["properties"])
    except (ValueError, KeyError, TypeError, struct.error):
        return None
