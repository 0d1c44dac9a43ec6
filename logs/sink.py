"""Where a session log's records become an MCAP file: in the writing process, or in one of its own.

:class:`SessionLog <logs.writer.SessionLog>` encodes every record (CDR) on its writer thread and
hands it to a *sink* with the calls of ``mcap.writer.Writer`` (schemas, channels, messages,
metadata, attachments, chunk flushes). Two sinks:

- :class:`ThreadSink`: the ``mcap`` writer itself, on the log's writer thread. Chunk building, the
  message indexes, zstd compression and the file writes then run in the client's process and
  take its interpreter lock from the safety monitor (about 5 % of a core for 1 kHz F/T + 500 Hz
  arm, measured by ``bench/bench_logs.py``).
- :class:`ProcessSink`: the same writer in a child process (this file, run as a script). The log's
  thread only batches its calls (about every 10 ms, or every :data:`BATCH` records) and sends
  each batch as one pickled frame through a pipe; the child builds the chunks, compresses and
  writes. The child runs in a session of its own, so the operator's Ctrl-C and a terminal's
  hang-up reach only the client, which then closes the log as always; it ignores SIGINT, SIGTERM
  and SIGHUP for the same reason.

Crash safety with a child: if the client dies (``kill -9``), the child reads the end of the pipe,
closes the open chunk, fsyncs and exits: the ``.part`` file keeps everything sent up to the last
batch (10 ms) instead of the last chunk flush (0.5 s); ``feelit recover`` finishes it as before.
If the child dies or its disk fails, the next call raises :class:`OSError` on the log's thread
(the log records the error; :meth:`SessionLog.close` raises it, the ``.part`` is kept).

Frames on both pipes: a 4-byte little-endian length, then a pickled tuple. Pickle is used only
between a client and the child it started.
"""
from __future__ import annotations

import argparse
import logging
import os
import pickle
import signal
import struct
import subprocess
import sys
import threading
from typing import Any, BinaryIO, Protocol

from mcap.writer import CompressionType, Writer as McapWriter

__all__ = ["Sink", "ThreadSink", "ProcessSink", "BATCH", "COMPRESSION", "main"]

log = logging.getLogger(__name__)

#: compression names -> the mcap writer's
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
#: records per frame at most (a frame is also sent at the end of every pass of the log's thread)
BATCH = 512
#: how long :meth:`ProcessSink.finish` and :meth:`ProcessSink.sync` wait for the child (s)
REPLY_TIMEOUT_S = 60.0
_LEN = struct.Struct("<I")
#: the pipe's buffer (Linux F_SETPIPE_SZ): ~1 s of a live session's records, so a child that is
#: scheduled late never makes the log's thread wait
_PIPE_BYTES = 1 << 20
_F_SETPIPE_SZ = 1031


class Sink(Protocol):
    """The calls :class:`logs.writer.SessionLog` makes (those of ``mcap.writer.Writer``, plus
    :meth:`commit`, :meth:`finish` with fsync and close, and :meth:`abandon`)."""

    def register_schema(self, name: str, encoding: str, data: bytes) -> int: ...

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str]) -> int: ...

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int) -> None: ...

    def add_metadata(self, name: str, data: dict[str, str]) -> None: ...

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str,
                       data: bytes) -> None: ...

    def flush(self) -> None:
        """Close the open chunk and write it (no fsync)."""

    def commit(self) -> None:
        """Hand over what was added so far (a child sink: send the batch; raises OSError if the
        child failed)."""

    def sync(self, timeout_s: float) -> bool:
        """Flush, and wait until the chunk is in the file."""

    def finish(self) -> None:
        """Write the summary and footer, fsync and close the file (raises OSError on failure)."""

    def abandon(self) -> None:
        """Close the file as it is (after a failure; the ``.part`` stays for ``feelit recover``)."""

    @property
    def pid(self) -> int | None:
        """The writing process's pid when it is not this one."""

    def child_cpu_s(self) -> float | None:
        """That process's CPU time (s) once it has finished; None for this process."""


def _writer(fh: BinaryIO, chunk_size: int, compression: str, library: str) -> McapWriter:
    w = McapWriter(fh, chunk_size=chunk_size, compression=COMPRESSION[compression])
    w.start(profile="ros2", library=library)
    return w


class ThreadSink:
    """The ``mcap`` writer on the calling thread, writing ``fh`` (opened by the caller)."""

    def __init__(self, fh: BinaryIO, chunk_size: int, compression: str, library: str) -> None:
        self._fh = fh
        self._w = _writer(fh, chunk_size, compression, library)
        self.register_schema = self._w.register_schema
        self.register_channel = self._w.register_channel
        self.add_message = self._w.add_message
        self.add_metadata = self._w.add_metadata
        self.add_attachment = self._w.add_attachment
        self.flush = self._w.flush

    pid = None  #: written in this process

    def commit(self) -> None:
        pass

    def sync(self, timeout_s: float) -> bool:
        self._w.flush()
        return True

    def child_cpu_s(self) -> float | None:
        return None

    def finish(self) -> None:
        self._w.finish()
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()

    def abandon(self) -> None:
        try:
            self._fh.close()
        except OSError:
            pass


def _send(fd: int, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_LEN.pack(len(data)) + data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _recv(fd: int) -> Any:
    """One frame, or None at the end of the pipe."""
    head = _read_exact(fd, _LEN.size)
    if head is None:
        return None
    body = _read_exact(fd, _LEN.unpack(head)[0])
    if body is None:
        return None
    return pickle.loads(body)


def _read_exact(fd: int, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = os.read(fd, n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


class ProcessSink:
    """The ``mcap`` writer in a child process writing ``path`` (created, empty, by the caller).

    Schema and channel ids are assigned here as ``mcap``'s writer assigns them (1, 2, ... in call
    order) and checked by the child. ``child_cpu_s()`` reports the child's CPU time after
    :meth:`finish` (for the benchmarks)."""

    def __init__(self, path: str | os.PathLike[str], chunk_size: int, compression: str, library: str) -> None:
        if compression not in COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(COMPRESSION)}, got {compression!r}")
        # this file run as a script: the child imports mcap and the standard library only (not the logs
        # package, which pulls numpy: 0.25 s more start-up). Through -c with sys.path[0] dropped, so that
        # neither the working directory nor this folder's modules shadow a library's, while PYTHONPATH
        # and site-packages stay as the client has them
        boot = "import sys, runpy; del sys.path[0]; sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')"
        cmd = [sys.executable, "-c", boot, os.path.abspath(__file__), os.fspath(path), str(int(chunk_size)),
               compression, library]
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, start_new_session=True,
                                      close_fds=True)
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._out = self._proc.stdin.fileno()
        self._in = self._proc.stdout.fileno()
        try:
            import fcntl

            fcntl.fcntl(self._out, _F_SETPIPE_SZ, _PIPE_BYTES)
        except (ImportError, OSError):  # not Linux, or above /proc/sys/fs/pipe-max-size: the default buffer
            pass
        self._ops: list[tuple] = []
        self._schemas = 0
        self._channels = 0
        self._token = 0
        self._cond = threading.Condition()
        self._acked = 0
        self._done = False
        self._error: str | None = None
        self._cpu_s: float | None = None
        self._ready = False
        self._reader = threading.Thread(target=self._read_replies, name=f"ProcessSink({self._proc.pid})", daemon=True)
        self._reader.start()
        # the child says when it ignores the client's signals and has the file open (about 0.1 s): a
        # SIGTERM to the whole group before that would end it, and a child that cannot start is an
        # error here rather than at the first write
        with self._cond:
            self._cond.wait_for(lambda: self._ready or self._error is not None, REPLY_TIMEOUT_S)
        if not self._ready:
            self._proc.kill()
            self._close_pipes()
            self._reap()
            raise OSError(f"log writer process did not start: {self._error or 'no answer'}")

    @property
    def pid(self) -> int:
        return self._proc.pid

    # the writer's calls: appended to the batch
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._schemas += 1
        self._ops.append(("schema", name, encoding, data, self._schemas))
        return self._schemas

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str]) -> int:
        self._channels += 1
        self._ops.append(("channel", topic, message_encoding, schema_id, dict(metadata), self._channels))
        return self._channels

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        ops = self._ops
        ops.append((channel_id, log_time, data, publish_time, sequence))
        if len(ops) >= BATCH:
            self.commit()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._ops.append(("meta", name, dict(data)))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        self._ops.append(("att", create_time, log_time, name, media_type, bytes(data)))

    def flush(self) -> None:
        self._ops.append(("flush",))
        self.commit()

    def commit(self) -> None:
        if self._error is not None:
            raise OSError(f"log writer process failed: {self._error}")
        if not self._ops:
            return
        ops, self._ops = self._ops, []
        try:
            _send(self._out, ops)
        except OSError as e:  # the child is gone
            self._fail(f"log writer process {self._proc.pid} ended ({e.strerror or e})")
            raise OSError(f"log writer process failed: {self._error}") from None

    def sync(self, timeout_s: float) -> bool:
        self._token += 1
        token = self._token
        self._ops.append(("flush",))
        self._ops.append(("sync", token))
        self.commit()
        with self._cond:
            return self._cond.wait_for(lambda: self._acked >= token or self._error is not None, timeout_s) \
                and self._error is None

    def finish(self) -> None:
        self._ops.append(("finish",))
        self.commit()
        with self._cond:
            ok = self._cond.wait_for(lambda: self._done or self._error is not None, REPLY_TIMEOUT_S)
        self._close_pipes()
        if not ok:
            self._proc.kill()
            self._error = self._error or f"no answer in {REPLY_TIMEOUT_S:.0f} s"
        self._reap()
        if self._error is not None or not self._done:
            raise OSError(f"log writer process failed: {self._error}")

    def abandon(self) -> None:
        """Close the pipe: the child closes its chunk and exits, the ``.part`` stays unfinished."""
        self._close_pipes()
        self._reap()

    def child_cpu_s(self) -> float | None:
        """The child's user + system CPU time (s), known once it has finished."""
        return self._cpu_s

    def _close_pipes(self) -> None:
        try:
            self._proc.stdin.close()  # type: ignore[union-attr]
        except OSError:
            pass

    def _reap(self) -> None:
        """Wait for the child (killed after REPLY_TIMEOUT_S), then close its reply pipe (no zombie, no
        open descriptor left behind)."""
        try:
            self._proc.wait(REPLY_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._reader.join(1.0)
        try:
            self._proc.stdout.close()  # type: ignore[union-attr]
        except OSError:
            pass

    def _fail(self, why: str) -> None:
        with self._cond:
            if self._error is None:
                self._error = why
            self._cond.notify_all()

    def _read_replies(self) -> None:
        while True:
            try:
                msg = _recv(self._in)
            except (OSError, pickle.UnpicklingError, EOFError) as e:
                msg = ("error", f"unreadable reply ({e})")
            if msg is None:
                if not self._done:
                    self._fail(f"log writer process {self._proc.pid} ended without finishing the file")
                return
            kind = msg[0]
            with self._cond:
                if kind == "ready":
                    self._ready = True
                elif kind == "ack":
                    self._acked = max(self._acked, msg[1])
                elif kind == "done":
                    self._done, self._cpu_s = True, msg[1]
                elif kind == "error":
                    self._error = self._error or msg[1]
                self._cond.notify_all()
            if kind in ("done", "error"):
                return


# ---------------------------------------------------------------------------------------------- child


def _serve(inp: int, out: int, path: str, chunk_size: int, compression: str, library: str) -> int:
    """The child's loop: apply every frame's calls to an ``mcap`` writer until "finish" or the end
    of the pipe."""
    fh = open(path, "r+b")
    fh.truncate(0)
    w = _writer(fh, chunk_size, compression, library)
    _send(out, ("ready",))
    add_message = w.add_message
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    while True:
        ops = _recv(inp)
        if ops is None:  # the client is gone without finishing: keep what arrived, as a complete chunk
            w.flush()
            os.fsync(fh.fileno())
            fh.close()
            log.warning("log writer: the client ended without closing %s; the file is kept unfinished", path)
            return 0
        for op in ops:
            k = op[0]
            if type(k) is int:
                add_message(channel_ids[k], op[1], op[2], op[3], op[4])
            elif k == "schema":
                schema_ids[op[4]] = w.register_schema(op[1], op[2], op[3])
            elif k == "channel":
                channel_ids[op[5]] = w.register_channel(op[1], op[2], schema_ids[op[3]], op[4])
            elif k == "meta":
                w.add_metadata(op[1], op[2])
            elif k == "att":
                w.add_attachment(create_time=op[1], log_time=op[2], name=op[3], media_type=op[4], data=op[5])
            elif k == "flush":
                w.flush()
            elif k == "sync":
                try:
                    _send(out, ("ack", op[1]))
                except OSError:  # the client is gone: what is still in the pipe is written all the same
                    pass
            elif k == "finish":
                w.finish()
                fh.flush()
                os.fsync(fh.fileno())
                fh.close()
                t = os.times()
                _send(out, ("done", t.user + t.system))
                return 0
            else:
                raise ValueError(f"unknown log writer call {k!r}")


def main(argv: list[str] | None = None) -> int:
    """``python logs/sink.py PATH CHUNK_SIZE COMPRESSION LIBRARY``: the child (started by
    :class:`ProcessSink`; frames on stdin, replies on stdout)."""
    ap = argparse.ArgumentParser(prog="logs/sink.py", description="feelit's MCAP writer process")
    ap.add_argument("path")
    ap.add_argument("chunk_size", type=int)
    ap.add_argument("compression", choices=sorted(COMPRESSION))
    ap.add_argument("library")
    a = ap.parse_args(argv)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)  # the client closes the log; its end of the pipe ends this
    logging.basicConfig(level=logging.WARNING, format="feelit log writer: %(message)s")
    inp, out = sys.stdin.buffer.fileno(), sys.stdout.buffer.fileno()
    try:
        return _serve(inp, out, a.path, a.chunk_size, a.compression, a.library)
    except BaseException as e:  # disk full, a bad frame: tell the client, which raises it
        try:
            _send(out, ("error", f"{type(e).__name__}: {e}"))
        except OSError:
            pass
        return 1


if __name__ == "__main__":
    sys.exit(main())
