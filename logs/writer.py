"""``SessionLog``: one crash-safe MCAP file per session, written on a background thread.

Any thread may call the ``log_*`` / ``write`` methods: they only append a small
tuple to a bounded queue (a ``collections.deque``; appends are atomic under the
GIL) and never block.  When the queue is full the item is dropped and counted
per topic; the counts are logged as a warning and stored in the file at close.

One writer thread serialises (CDR: ``mcap_ros2``'s encoder, with a ``struct``
fast path for the flat hot types, see :mod:`logs.fastcdr`) and hands the records
to the ``mcap`` writer, chunked and zstd-compressed, which by default runs in a
child process (:mod:`logs.sink`: chunk building, compression and file writes
then never hold the client's interpreter lock).  Crash safety: the open chunk
is closed (``mcap.writer.Writer.flush``) at least every ``flush_interval_s``
(0.5 s) and whenever it exceeds ``chunk_size`` (1 MiB), so after ``kill -9`` of
the writer everything but the last ~0.5 s is on disk as complete chunks; after
``kill -9`` of the client, its writer process keeps everything it was sent (up to
the last ~10 ms batch) and closes the chunk.  The file is
written as ``NAME.mcap.part`` and renamed to ``NAME.mcap`` on a clean close (also
on exceptions, SIGINT and SIGTERM), so a crashed session is recognisable by its
name; ``feelit recover`` rewrites it into a finished file.

Timestamps (rosbag2's and MCAP's convention): the MCAP *publish time* is the
sample's own host time (``host_ns`` of a driver sample, or the ``time_ns`` given to
:meth:`SessionLog.write`); the MCAP *log time* is when the recorder wrote the
message, in the same clock: the latest host time the writer has been handed so far,
``log_time = max(previous log time in the file, publish time)``.  So log times never
decrease across the whole file (``mcap doctor --strict-message-order`` passes)
however late an item reaches the queue (a batch written after a drag, a driver
thread that was scheduled late), and ``log_time - publish_time`` is the recorder's
lag.  Header stamp = device time when the device has one (UR controller time; an
F/T device counter when its tick is known), else host time.  The MCAP ``sequence``
field carries the driver's ``seq`` (mod 2**32).  Readers take a sample's host time
from the publish time (:mod:`logs.reader`), which for files written before this
convention equals the log time.
"""
from __future__ import annotations

import atexit
import collections
import json
import logging
import os
import re
import signal
import socket
import sys
from struct import error as struct_error
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from mcap.well_known import MessageEncoding, SchemaEncoding

from drivers.types import ArmState, DeviceInfo, WrenchSample, WrenchStatus

from . import fastcdr, schema
from .sink import COMPRESSION, REPLY_TIMEOUT_S, ProcessSink, Sink, ThreadSink
from .messages import (
    ArmStatus,
    JointState,
    Message,
    PoseStamped,
    TwistStamped,
    WrenchStamped,
    WrenchStatusMsg,
    message_class,
    rotvec_to_quat,
)

__all__ = ["SessionLog", "LogStats", "PART_SUFFIX", "UR_JOINT_NAMES", "offered_qos_profiles"]

log = logging.getLogger(__name__)

PART_SUFFIX = ".part"
_NS = 1_000_000_000
UR_JOINT_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                  "wrist_2_joint", "wrist_3_joint")
#: topics written once and meant for late subscribers too (transient-local QoS in the channel metadata)
LATCHED_TOPICS = frozenset({"/tf_static"})
_TOPIC_RE = re.compile(r"^/[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")

# queue item kinds
_W, _A, _M, _META, _ATT, _SYNC = range(6)


def offered_qos_profiles(reliable: bool = True, latched: bool = False) -> str:
    """The ``offered_qos_profiles`` channel metadata rosbag2 writes (YAML), used by ``ros2 bag play``.

    Values are the rmw enums: history 1 keep-last, reliability 1 reliable / 2 best
    effort, durability 2 volatile / 1 transient local, liveliness 1 automatic; durations
    "infinite".  ``latched``: what tf2's static broadcaster offers (depth 1, transient local),
    so ``ros2 bag play`` re-publishes ``/tf_static`` to late subscribers.
    """
    inf = "\n    sec: 2147483647\n    nsec: 4294967295"
    return (
        f"- history: 1\n  depth: {1 if latched else 100}\n  reliability: {1 if reliable else 2}\n"
        f"  durability: {1 if latched else 2}\n"
        f"  deadline:{inf}\n  lifespan:{inf}\n  liveliness: 1\n  liveliness_lease_duration:{inf}\n"
        "  avoid_ros_namespace_conventions: false"
    )


@dataclass
class LogStats:
    """What a session log wrote and lost (also stored as metadata ``feelit.log_stats``)."""

    path: str
    messages: int = 0
    messages_by_topic: dict[str, int] = field(default_factory=dict)
    dropped_by_topic: dict[str, int] = field(default_factory=dict)
    encode_errors_by_topic: dict[str, int] = field(default_factory=dict)
    chunks_flushed: int = 0
    clean: bool = False

    @property
    def dropped(self) -> int:
        return sum(self.dropped_by_topic.values())

    def as_metadata(self) -> dict[str, str]:
        return {
            "messages": str(self.messages),
            "dropped": str(self.dropped),
            "dropped_by_topic": json.dumps(self.dropped_by_topic, sort_keys=True),
            "encode_errors_by_topic": json.dumps(self.encode_errors_by_topic, sort_keys=True),
            "messages_by_topic": json.dumps(self.messages_by_topic, sort_keys=True),
        }


def _meta_value(name: str, key: Any, value: Any) -> str:
    if not isinstance(key, str):
        raise ValueError(f"metadata {name!r}: keys must be str, got {key!r}")
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, int, float)):
        return repr(value)
    raise ValueError(f"metadata {name!r}: value of {key!r} must be str, int, float or bool, got {type(value).__name__}")


def _software_version() -> str:
    try:
        from importlib.metadata import version

        return version("feelit")
    except Exception:
        return "unknown"


class SessionLog:
    """A session log file (context manager); see the module docstring.

    :param path: the final file name, must end in ``.mcap``; written as ``path + ".part"``.
    :param overwrite: replace an existing ``path`` (or stale ``.part``) instead of refusing.
    :param metadata: ``{record name: {key: value}}`` written first (values str/int/float/bool).
    :param queue_size: bound of the queue between callers and the writer thread (items).
    :param chunk_size: a chunk is closed when it exceeds this many bytes (uncompressed).
    :param flush_interval_s: ... and at least this often (real time).
    :param fast_cdr: use the ``struct`` fast path for flat types (False: ``mcap_ros2`` only).
    :param handle_signals: turn SIGTERM into ``SystemExit`` (main thread only, if SIGTERM
        has its default action) so the file is closed; SIGINT already raises KeyboardInterrupt.
    :param writer: ``"process"``: chunks, compression and file writes in a child process
        (:class:`logs.sink.ProcessSink`), off the caller's interpreter lock; ``"thread"``: all on
        the log's writer thread (:class:`logs.sink.ThreadSink`). The file is the same.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        overwrite: bool = False,
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
        queue_size: int = 100_000,
        chunk_size: int = 1 << 20,
        flush_interval_s: float = 0.5,
        compression: str = "zstd",
        fast_cdr: bool = True,
        handle_signals: bool = True,
        writer: str = "process",
    ) -> None:
        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise ValueError(f"session log name must end in .mcap (ROS 2 tools need it): {self.path}")
        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        if not (0 < flush_interval_s <= 60):
            raise ValueError("flush_interval_s must be in (0, 60]")
        if compression not in COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(COMPRESSION)}, got {compression!r}")
        if writer not in ("process", "thread"):
            raise ValueError(f"writer must be 'process' or 'thread', got {writer!r}")
        self.part_path = self.path.with_name(self.path.name + PART_SUFFIX)
        if not overwrite:
            if self.path.exists():
                raise FileExistsError(f"{self.path} exists (pass overwrite=True to replace it)")
            if self.part_path.exists():
                raise FileExistsError(f"{self.part_path} exists: an unfinished earlier session? "
                                      "(`feelit recover` it, or pass overwrite=True)")
        # validate metadata before touching the disk
        meta = [(n, {k: _meta_value(n, k, v) for k, v in d.items()}) for n, d in (metadata or {}).items()]

        fh = open(self.part_path, "wb" if overwrite else "xb")
        library = f"feelit-logs/{_software_version()} {_mcap_library()}"
        self._sink: Sink
        if writer == "process":
            fh.close()
            try:
                self._sink = ProcessSink(self.part_path, chunk_size, compression, library)
            except BaseException:
                self.part_path.unlink(missing_ok=True)  # empty: nothing for `feelit recover`, nothing to refuse
                raise
        else:
            self._sink = ThreadSink(fh, chunk_size, compression, library)
        self._fast = fast_cdr
        self._overwrite = overwrite
        self._flush_interval = float(flush_interval_s)
        #: writer-thread poll period when the queue is empty (10 ms: 100 wake-ups/s; the queue
        #: absorbs what arrives meanwhile, ~30 items in a live session)
        self._idle_sleep_s = min(0.01, self._flush_interval / 10)
        self._q: collections.deque = collections.deque()
        self._maxq = int(queue_size)
        self._lock = threading.Lock()
        self._topic_types: dict[str, type] = {}
        self._stats = LogStats(path=str(self.path))
        self._closed = False
        self._closing = False
        self._close_started = False
        self._error: BaseException | None = None
        self._late = 0
        self._close_hooks: list[Any] = []
        # writer-thread state
        self._schemas: dict[str, int] = {}
        #: ``fn(topic, ros_type, cdr_bytes, log_time_ns)`` called on the writer thread for every
        #: record written (a live view sends the same bytes); see :meth:`add_tap`
        self._taps: list[Any] = []
        self._channels: dict[str, int] = {}
        self._encoders: dict[str, Any] = {}
        self._checked: set[type] = set()
        self._arm_status: dict[str, tuple] = {}
        #: the latest log time written (ns): log times never go below it (see the module docstring)
        self._log_clock = 0
        self._last_flush = time.monotonic()
        self._dirty = False

        self._put_always((_META, "feelit.session", self._session_metadata()))
        for name, d in meta:
            self._put_always((_META, name, d))
        self._thread = threading.Thread(target=self._run, name=f"SessionLog({self.path.name})", daemon=True)
        self._thread.start()
        atexit.register(self._atexit)
        self._prev_sigterm: Any = None
        if handle_signals and threading.current_thread() is threading.main_thread():
            try:
                if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
                    self._prev_sigterm = signal.signal(signal.SIGTERM, _sigterm_to_exit)
            except (ValueError, OSError):  # not supported here
                self._prev_sigterm = None
        log.info("logging session to %s", self.part_path)

    # ------------------------------------------------------------------ producer side

    def _session_metadata(self) -> dict[str, str]:
        # wall-clock offset of the monotonic host stamps (same definition as
        # drivers.clock.wall_offset_ns; logs imports only drivers.types)
        m0 = time.monotonic_ns()
        wall = time.time_ns()
        m1 = time.monotonic_ns()
        wall_offset_ns = wall - (m0 + m1) // 2
        return {
            "software_version": _software_version(),
            "command_line": json.dumps(sys.argv),
            "python": sys.version.split()[0],
            "host": socket.gethostname(),
            "start_wall_time_ns": str(time.time_ns()),
            "wall_offset_ns": str(wall_offset_ns),
            "writer": _mcap_library(),
        }

    def _put_always(self, item: tuple) -> None:
        if self._closed or self._closing:
            raise ValueError(f"session log {self.path} is closed")
        self._q.append(item)

    def _drop(self, topic: str) -> None:
        with self._lock:
            if self._closed:
                self._late += 1
                if self._late == 1:
                    log.warning("%s: writes after close are discarded (topic %s)", self.path.name, topic)
                return
            d = self._stats.dropped_by_topic
            d[topic] = d.get(topic, 0) + 1
            if d[topic] == 1:
                log.warning("%s: queue full, dropping messages on %s (counted, reported at close)",
                            self.path.name, topic)

    def _bind(self, topic: str, cls: type) -> None:
        t = self._topic_types.get(topic)
        if t is cls:
            return
        with self._lock:
            t = self._topic_types.get(topic)
            if t is None:
                if not _TOPIC_RE.match(topic):
                    raise ValueError(f"invalid topic name {topic!r} (ROS 2 names: /a/b_c, letters, digits, _)")
                self._topic_types[topic] = cls
                return
        if t is not cls:
            raise ValueError(f"topic {topic} carries {t.__name__}, not {cls.__name__}")

    def log_wrench(self, sample: WrenchSample, topic: str = "/ft/wrench", frame_id: str = "ft_sensor", *,
                   device_tick_ns: int | None = None) -> bool:
        """Log one F/T sample as ``geometry_msgs/WrenchStamped`` (N, Nm, sensor frame ``frame_id``).

        ``device_tick_ns``: nanoseconds per unit of ``sample.device_counter`` when that
        counter is a device clock (e.g. 1000 for a microsecond counter); then the header
        stamp is the device time, else the host time.  Samples whose status is not OK are
        also logged on ``topic + "/status"`` (``feelit_msgs/WrenchStatus``).
        Returns False if the item was dropped (queue full or log closed).
        """
        if topic not in self._topic_types:
            if not isinstance(sample, WrenchSample):
                raise ValueError(f"log_wrench takes a drivers.types.WrenchSample, got {type(sample).__name__}")
            self._bind(topic, WrenchStamped)
            self._bind(topic + "/status", WrenchStatusMsg)
            if not isinstance(frame_id, str) or "\x00" in frame_id:
                raise ValueError(f"frame_id must be a str without NUL, got {frame_id!r}")
        q = self._q
        if len(q) >= self._maxq or self._closing:
            self._drop(topic)
            return False
        q.append((_W, topic, frame_id, sample, device_tick_ns))
        return True

    def log_arm_state(self, state: ArmState, prefix: str = "/arm", frame_id: str = "base") -> bool:
        """Log one arm sample: ``/arm/tcp_pose`` (PoseStamped), ``/arm/tcp_speed`` (TwistStamped),
        ``/arm/joint_states`` (JointState, UR joint names), ``/arm/wrench`` (WrenchStamped, when the
        arm has a TCP wrench) and ``/arm/status`` (ArmStatus, first sample and on change).

        All in the base frame; header stamp = controller time (``device_time_s``) when known.
        """
        if prefix + "/tcp_pose" not in self._topic_types:
            if not isinstance(state, ArmState):
                raise ValueError(f"log_arm_state takes a drivers.types.ArmState, got {type(state).__name__}")
            for suffix, cls in (("/tcp_pose", PoseStamped), ("/tcp_speed", TwistStamped),
                                ("/joint_states", JointState), ("/wrench", WrenchStamped), ("/status", ArmStatus)):
                self._bind(prefix + suffix, cls)
        q = self._q
        if len(q) >= self._maxq or self._closing:
            self._drop(prefix + "/tcp_pose")
            return False
        q.append((_A, state, prefix, frame_id))
        return True

    def write(self, topic: str, msg: Message, log_time_ns: int, sequence: int = 0) -> bool:
        """Log a typed record (a :mod:`logs.messages` dataclass) that belongs to host time ``log_time_ns``.

        ``log_time_ns`` becomes the record's MCAP publish time; its log time is
        ``max(latest log time, log_time_ns)`` (module docstring), so a batch written after
        the fact (e.g. a drag's friction trace) keeps its own times and the file its order."""
        cls = type(msg)
        if topic not in self._topic_types or self._topic_types[topic] is not cls:
            if not isinstance(msg, Message) or message_class(cls.ROS_TYPE) is not cls:
                raise ValueError(f"write() takes a logs.messages record, got {cls.__name__}")
            self._bind(topic, cls)
        if isinstance(log_time_ns, bool) or not isinstance(log_time_ns, int) or not 0 <= log_time_ns < 2**64:
            raise ValueError(f"log_time_ns must be a non-negative int (ns), got {log_time_ns!r}")
        q = self._q
        if len(q) >= self._maxq or self._closing:
            self._drop(topic)
            return False
        q.append((_M, topic, msg, log_time_ns, sequence & 0xFFFFFFFF))
        return True

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Add a metadata record (never dropped). Values: str, or int/float/bool (stored as repr)."""
        if not isinstance(name, str) or not name:
            raise ValueError("metadata name must be a non-empty str")
        self._put_always((_META, name, {k: _meta_value(name, k, v) for k, v in data.items()}))

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream",
                       log_time_ns: int | None = None) -> None:
        """Attach a file's bytes (e.g. the config TOML, ``media_type="application/toml"``). Never dropped."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise ValueError(f"attachment {name!r}: data must be bytes")
        t = time.monotonic_ns() if log_time_ns is None else int(log_time_ns)
        self._put_always((_ATT, name, bytes(data), media_type, t))

    def add_file(self, path: str | os.PathLike[str], name: str | None = None, media_type: str | None = None) -> None:
        """Attach a file from disk (media type guessed from the suffix)."""
        p = Path(path)
        data = p.read_bytes()
        if media_type is None:
            media_type = {".toml": "application/toml", ".json": "application/json", ".yaml": "application/yaml",
                          ".txt": "text/plain", ".csv": "text/csv"}.get(p.suffix, "application/octet-stream")
        self.add_attachment(name or p.name, data, media_type)

    def add_device_info(self, info: DeviceInfo, role: str) -> None:
        """Record a connected device's identity (metadata ``device.<role>``, e.g. role "ft", "arm")."""
        if not isinstance(info, DeviceInfo):
            raise ValueError(f"add_device_info takes a drivers.types.DeviceInfo, got {type(info).__name__}")
        d = {"kind": info.kind, "model": info.model, "serial": info.serial, "firmware": info.firmware,
             "address": info.address}
        d.update({f"extra.{k}": str(v) for k, v in info.extra.items()})
        self.add_metadata(f"device.{role}", d)

    def add_config_file(self, path: str | os.PathLike[str], name: str) -> None:
        """Attach a TOML file (config, material table) and store its values as metadata ``name``
        with dotted keys (``section.key``; non-string values as TOML/JSON text)."""
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            import tomli as tomllib  # type: ignore[no-redef]

        p = Path(path)
        raw = p.read_bytes()
        try:
            doc = tomllib.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
            raise ValueError(f"{p}: not a TOML file ({e})") from None
        flat: dict[str, str] = {}

        def walk(prefix: str, v: Any) -> None:
            if isinstance(v, dict):
                for k, x in v.items():
                    walk(f"{prefix}.{k}" if prefix else str(k), x)
            else:
                flat[prefix] = v if isinstance(v, str) else json.dumps(v, default=str)

        walk("", doc)
        flat["_source_file"] = str(p)
        self.add_metadata(name, flat)
        self.add_attachment(p.name, raw, "application/toml")

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until everything queued so far is written and the open chunk is closed."""
        ev = threading.Event()
        self._put_always((_SYNC, ev))
        return ev.wait(timeout_s)

    def stats(self) -> LogStats:
        """A snapshot of the counters (messages, drops, encode errors)."""
        with self._lock:
            s = self._stats
            return LogStats(s.path, s.messages, dict(s.messages_by_topic), dict(s.dropped_by_topic),
                            dict(s.encode_errors_by_topic), s.chunks_flushed, s.clean)

    @property
    def backlog(self) -> int:
        """Items waiting for the writer thread (offline producers may wait on it instead of dropping)."""
        return len(self._q)

    @property
    def writer_pid(self) -> int | None:
        """The writer process's pid (None when writing in this process)."""
        return self._sink.pid

    @property
    def writer_process_cpu_s(self) -> float | None:
        """The writer process's CPU time (s), known after :meth:`close`; None when writing in this process."""
        return self._sink.child_cpu_s()

    @property
    def closed(self) -> bool:
        return self._closed

    def add_close_hook(self, fn: Any) -> None:
        """Call ``fn()`` when the log starts closing, before the queue is drained for the last time
        (hooks run once, last added first; e.g. a stream recorder's ``stop``, so its last samples are
        written).  A hook that raises is logged and does not stop the close."""
        with self._lock:
            self._close_hooks.append(fn)

    def close(self, reason: str = "closed") -> LogStats:
        """Drain the queue, write drop counts and the summary, fsync, rename ``.part`` -> ``.mcap``.

        Idempotent.  Raises OSError if the writer failed (the ``.part`` file is kept).
        """
        with self._lock:
            hooks, self._close_hooks = self._close_hooks[::-1], []
        for fn in hooks:
            try:
                fn()
            except Exception as e:
                log.error("%s: a close hook failed: %s", self.path.name, e)
        with self._lock:
            if self._closed or self._close_started:
                already = True
            else:
                already = False
                # (_closing alone may already be set by a writer that failed: its error is raised below)
                self._close_started = self._closing = True
        if already:
            if self._thread.is_alive() and threading.current_thread() is not self._thread:
                self._thread.join()
            return self.stats()
        self._stop_reason = reason
        self._thread.join()
        with self._lock:
            self._closed = True
            late = len(self._q)  # appended by a racing caller after the writer's last look
            self._q.clear()
        if late:
            self._late += late
            log.warning("%s: %d items arrived while closing and were not written", self.path.name, late)
        try:
            atexit.unregister(self._atexit)
        except Exception:  # pragma: no cover
            pass
        if self._prev_sigterm is not None and threading.current_thread() is threading.main_thread():
            try:
                if signal.getsignal(signal.SIGTERM) is _sigterm_to_exit:
                    signal.signal(signal.SIGTERM, self._prev_sigterm)
            except (ValueError, OSError):  # pragma: no cover
                pass
        if self._error is not None:
            self._sink.abandon()
            raise OSError(f"session log {self.part_path} failed: {self._error}")
        s = self._stats
        if s.dropped:
            log.warning("%s: %d messages dropped (queue full): %s", self.path.name, s.dropped,
                        ", ".join(f"{t}={n}" for t, n in sorted(s.dropped_by_topic.items())))
        if not self._overwrite and self.path.exists():
            raise FileExistsError(f"{self.path} appeared while logging; the session is kept in {self.part_path}")
        os.replace(self.part_path, self.path)
        s.clean = True
        log.info("session log %s closed: %d messages, %d dropped", self.path, s.messages, s.dropped)
        return self.stats()

    def _atexit(self) -> None:
        try:
            self.close("interpreter exit")
        except Exception as e:  # pragma: no cover
            log.error("closing %s at exit failed: %s", self.path, e)

    def __enter__(self) -> "SessionLog":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close("closed")
            return
        try:
            self.close(f"exception: {exc_type.__name__}: {exc}"[:500])
        except OSError as e:  # the writer failed too: say so, and let the exception in flight (Ctrl-C...) go on
            log.error("%s", e)

    # ------------------------------------------------------------------ writer thread

    def _run(self) -> None:
        q = self._q
        popleft = q.popleft
        handle = self._handle
        try:
            while True:
                n = 0
                while q:
                    item = popleft()
                    handle(item)
                    n += 1
                    if n & 255 == 0 and time.monotonic() - self._last_flush >= self._flush_interval:
                        self._flush_chunk()
                self._sink.commit()
                if self._dirty and time.monotonic() - self._last_flush >= self._flush_interval:
                    self._flush_chunk()
                if self._closing and not q:
                    break
                time.sleep(self._idle_sleep_s)
            self._finish()
        except BaseException as e:  # disk full, closed file...: keep the error for close()
            self._error = e
            log.error("session log %s: writer failed: %s", self.part_path, e)
            self._closing = True
            q.clear()

    def _finish(self) -> None:
        s = self._stats
        self._sink.add_metadata("feelit.log_stats", {**s.as_metadata(), "clean_close": "true",
                                                     "close_reason": getattr(self, "_stop_reason", "closed")})
        self._sink.finish()

    def _flush_chunk(self, wait: bool = False) -> None:
        """Close the open chunk; ``wait``: until the sink confirms it is in the file (``flush()``)."""
        if not wait:
            self._sink.flush()
        elif not self._sink.sync(REPLY_TIMEOUT_S):
            raise OSError("the log writer process did not confirm a flush")
        self._last_flush = time.monotonic()
        self._dirty = False
        self._stats.chunks_flushed += 1

    def _channel(self, topic: str, ros_type: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(ros_type)
            if sid is None:
                sid = self._sink.register_schema(ros_type, SchemaEncoding.ROS2,
                                                 schema.full_definition(ros_type).encode())
                self._schemas[ros_type] = sid
            ch = self._sink.register_channel(topic, MessageEncoding.CDR, sid,
                                             {"offered_qos_profiles": offered_qos_profiles(
                                                 latched=topic in LATCHED_TOPICS)})
            self._channels[topic] = ch
        return ch

    def _encoder(self, ros_type: str) -> Any:
        enc = self._encoders.get(ros_type)
        if enc is None:
            # mcap_ros2 has no public encoder without its own writer: its private serialize_dynamic,
            # pinned in pyproject.toml and checked by tests/logs/test_logs_messages.py
            from mcap_ros2._dynamic import serialize_dynamic

            enc = serialize_dynamic(ros_type, schema.full_definition(ros_type))[ros_type]
            self._encoders[ros_type] = enc
        return enc

    def add_tap(self, fn: Any) -> None:
        """Also hand every record this log writes to ``fn(topic, ros_type, cdr_bytes, log_time_ns)``,
        on the writer thread, after it is written (the bytes are encoded once). A tap that raises is
        logged and removed; it never costs the log a record."""
        self._taps = [*self._taps, fn]

    def _add(self, topic: str, ros_type: str, data: bytes, publish_time: int, seq: int) -> None:
        ch = self._channel(topic, ros_type)
        log_time = self._log_clock
        if publish_time > log_time:
            log_time = self._log_clock = publish_time
        self._sink.add_message(ch, log_time, data, publish_time, seq)
        s = self._stats
        s.messages += 1
        s.messages_by_topic[topic] = s.messages_by_topic.get(topic, 0) + 1
        self._dirty = True
        for tap in self._taps:
            try:
                tap(topic, ros_type, data, log_time)
            except Exception:
                log.exception("session log tap %r failed; removed", tap)
                self._taps = [t for t in self._taps if t is not tap]

    def _encode_msg(self, msg: Message) -> bytes:
        cls = type(msg)
        if self._fast and cls.ROS_TYPE in fastcdr.FLAT_TYPES:
            return self._flat(msg)
        if self._fast and cls is JointState:
            sec, nsec = divmod(msg.stamp_ns, _NS)  # type: ignore[attr-defined]
            enc = fastcdr.joint_state_encoder(msg.frame_id, msg.name, len(msg.position),  # type: ignore[attr-defined]
                                              len(msg.velocity), len(msg.effort))  # type: ignore[attr-defined]
            return enc(sec, nsec, *msg.position, *msg.velocity, *msg.effort)  # type: ignore[attr-defined]
        d = msg.to_ros()
        if cls not in self._checked:
            schema.check_fields(cls.ROS_TYPE, d)
            self._checked.add(cls)
        return self._encoder(cls.ROS_TYPE)(d)

    def _flat(self, msg: Message) -> bytes:
        sec, nsec = divmod(msg.stamp_ns, _NS)  # type: ignore[attr-defined]
        if isinstance(msg, WrenchStamped):
            vals = (*msg.force, *msg.torque)
        elif isinstance(msg, TwistStamped):
            vals = (*msg.linear, *msg.angular)
        else:
            vals = (*msg.position, *msg.orientation)  # type: ignore[attr-defined]
        return fastcdr.flat_encoder(msg.frame_id, len(vals))(sec, nsec, *vals)  # type: ignore[attr-defined]

    def _error_count(self, topic: str, e: BaseException) -> None:
        d = self._stats.encode_errors_by_topic
        d[topic] = d.get(topic, 0) + 1
        if d[topic] == 1:
            log.error("%s: cannot encode a message on %s: %s (counted)", self.path.name, topic, e)

    def _handle(self, item: tuple) -> None:
        kind = item[0]
        if kind == _W:
            _, topic, frame_id, s, tick = item
            try:
                stamp = s.host_ns if tick is None or s.device_counter is None else s.device_counter * tick
                if self._fast:
                    sec, nsec = divmod(stamp, _NS)
                    data = fastcdr.flat_encoder(frame_id, 6)(sec, nsec, *s.force_n, *s.torque_nm)
                else:
                    data = self._encode_msg(WrenchStamped(stamp, frame_id, s.force_n, s.torque_nm))
                self._add(topic, WrenchStamped.ROS_TYPE, data, s.host_ns, s.seq & 0xFFFFFFFF)
                if s.status != WrenchStatus.OK:
                    st = WrenchStatusMsg(stamp, frame_id, s.seq, int(s.status), s.device_counter)
                    self._add(topic + "/status", st.ROS_TYPE, self._encode_msg(st), s.host_ns, s.seq & 0xFFFFFFFF)
            except (ValueError, TypeError, OverflowError, struct_error) as e:
                self._error_count(topic, e)
        elif kind == _A:
            self._handle_arm(*item[1:])
        elif kind == _M:
            _, topic, msg, log_time, seq = item
            try:
                data = self._encode_msg(msg)
            except (ValueError, TypeError, OverflowError, struct_error) as e:
                self._error_count(topic, e)
                return
            self._add(topic, msg.ROS_TYPE, data, log_time, seq)
        elif kind == _META:
            self._sink.add_metadata(item[1], item[2])
        elif kind == _ATT:
            _, name, data, media_type, t = item
            self._sink.add_attachment(create_time=0, log_time=t, name=name, media_type=media_type, data=data)
        elif kind == _SYNC:
            self._flush_chunk(wait=True)
            item[1].set()

    def _handle_arm(self, st: ArmState, prefix: str, frame_id: str) -> None:
        topic = prefix + "/tcp_pose"
        try:
            stamp = st.host_ns if st.device_time_s is None else int(round(st.device_time_s * 1e9))
            t, seq = st.host_ns, st.seq & 0xFFFFFFFF
            p = st.tcp_pose
            if self._fast:
                # trusted driver types: pack directly (see logs.fastcdr), no record objects
                sec, nsec = divmod(stamp, _NS)
                self._add(topic, PoseStamped.ROS_TYPE,
                          fastcdr.flat_encoder(frame_id, 7)(sec, nsec, p[0], p[1], p[2], *rotvec_to_quat(p[3:])), t, seq)
                topic = prefix + "/tcp_speed"
                self._add(topic, TwistStamped.ROS_TYPE, fastcdr.flat_encoder(frame_id, 6)(sec, nsec, *st.tcp_speed),
                          t, seq)
                topic = prefix + "/joint_states"
                qd = st.joint_velocities_rad_s or ()
                enc = fastcdr.joint_state_encoder("", UR_JOINT_NAMES, len(st.joint_positions_rad), len(qd), 0)
                self._add(topic, JointState.ROS_TYPE, enc(sec, nsec, *st.joint_positions_rad, *qd), t, seq)
                if st.tcp_wrench is not None:
                    topic = prefix + "/wrench"
                    self._add(topic, WrenchStamped.ROS_TYPE,
                              fastcdr.flat_encoder(frame_id, 6)(sec, nsec, *st.tcp_wrench), t, seq)
            else:
                pose = PoseStamped(stamp, frame_id, p[:3], rotvec_to_quat(p[3:]))
                self._add(topic, pose.ROS_TYPE, self._encode_msg(pose), t, seq)
                topic = prefix + "/tcp_speed"
                tw = TwistStamped(stamp, frame_id, st.tcp_speed[:3], st.tcp_speed[3:])
                self._add(topic, tw.ROS_TYPE, self._encode_msg(tw), t, seq)
                topic = prefix + "/joint_states"
                js = JointState(stamp, "", UR_JOINT_NAMES, st.joint_positions_rad, st.joint_velocities_rad_s or ())
                self._add(topic, js.ROS_TYPE, self._encode_msg(js), t, seq)
                if st.tcp_wrench is not None:
                    topic = prefix + "/wrench"
                    w = WrenchStamped(stamp, frame_id, st.tcp_wrench[:3], st.tcp_wrench[3:])
                    self._add(topic, w.ROS_TYPE, self._encode_msg(w), t, seq)
            key = (int(st.robot_mode), int(st.safety_mode), st.program_running)
            if self._arm_status.get(prefix) != key:
                topic = prefix + "/status"
                a = ArmStatus(stamp, frame_id, st.seq, key[0], key[1], key[2])
                self._add(topic, a.ROS_TYPE, self._encode_msg(a), t, seq)
                self._arm_status[prefix] = key
        except (ValueError, TypeError, OverflowError, struct_error) as e:
            self._error_count(topic, e)


def _sigterm_to_exit(signum: int, frame: Any) -> None:
    # raise in the main thread so `with SessionLog(...)` blocks and atexit close the file
    raise SystemExit(128 + signum)


def _mcap_library() -> str:
    from mcap.writer import LIBRARY_IDENTIFIER

    try:
        from mcap_ros2 import __version__ as v2
    except Exception:  # pragma: no cover
        v2 = "?"
    return f"{LIBRARY_IDENTIFIER} mcap-ros2-support/{v2}"


