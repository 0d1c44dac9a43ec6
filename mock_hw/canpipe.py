"""A python-can bus between two processes on one host: the mock cell's CAN cable.

python-can's ``virtual`` bus connects buses in one process only, so a mock sensor on it
shares the client's interpreter lock: when the client is busy (a map update, a plan), the
"device" stops sending, which no real sensor does. :class:`PipeBus` is the nearest thing
to a CAN adapter's kernel buffer that needs no kernel module: the mock (``listen=True``)
owns a UNIX stream socket, the client connects to it with
``can.Bus(interface="feelit_pipe", channel=PATH)`` (registered as a python-can interface
plugin in pyproject.toml, so ``can:feelit_pipe:PATH`` is an ordinary ``open_ft`` spec), and
frames the client has not read yet wait (in the socket, then in the sender's own buffer of
4 MiB: about 80 s of a 2,000 frames/s stream) as they wait in a SocketCAN receive queue. A
sender whose buffer is full drops the frame and counts it (:attr:`PipeBus.overruns`), as an
adapter overruns.

Wire format, one fixed 24-byte record per frame, little-endian: ``float64`` timestamp
(the message's own, else ``time.time()`` at send), ``uint32`` arbitration id, ``uint8`` DLC, ``uint8`` flags
(bit 0 extended id, bit 1 remote, bit 2 error frame), two pad bytes, 8 data bytes.
"""
from __future__ import annotations

import collections
import errno
import logging
import os
import select
import socket
import struct
import threading
import time
from typing import Any

import can

__all__ = ["PipeBus"]

log = logging.getLogger(__name__)

_REC = struct.Struct("<dIBBxx8s")
_EXT, _RTR, _ERR = 1, 2, 4
_BUF_BYTES = 4 << 20


class PipeBus(can.BusABC):
    """One end of a point-to-point CAN link over a UNIX socket at ``channel`` (a path).

    ``listen=True``: this end creates the socket and accepts one peer at a time (the mock
    device's side; frames sent while no peer is connected are lost, as on a bus nobody
    listens to). ``listen=False`` (the client's side, what ``can.Bus`` builds): connect to
    an existing socket, retrying for ``connect_timeout_s``.
    """

    def __init__(self, channel: Any = None, *, listen: bool = False, connect_timeout_s: float = 2.0,
                 receive_own_messages: bool = False, **kwargs: Any) -> None:
        if not channel or not isinstance(channel, str):
            raise can.CanInterfaceNotImplementedError("feelit_pipe needs a socket path as its channel")
        self.channel_info = f"feelit_pipe {channel}"
        self._path = channel
        self._listen = listen
        self._lock = threading.Lock()
        self._rx: collections.deque[can.Message] = collections.deque()
        self._partial = b""
        self._out = bytearray()  #: frames sent but not yet taken by the socket (whole records, in order)
        self._peer: socket.socket | None = None
        self._server: socket.socket | None = None
        self.overruns = 0  #: frames dropped because the peer's buffer was full
        self._pending = threading.Event()
        self._closed = threading.Event()
        if listen:
            if os.path.exists(channel):
                os.unlink(channel)
            self._server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self._server.bind(channel)
            self._server.listen(1)
            self._server.setblocking(False)
        else:
            deadline = time.monotonic() + connect_timeout_s
            while True:
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                try:
                    s.connect(channel)
                    break
                except OSError as e:
                    s.close()
                    if time.monotonic() > deadline:
                        raise can.CanInitializationError(f"feelit_pipe: nobody listens at {channel}: {e}") from e
                    time.sleep(0.02)
            self._adopt(s)
        self._flusher = threading.Thread(target=self._flush_loop, name=f"canpipe-flush-{os.path.basename(channel)}",
                                         daemon=True)
        self._flusher.start()
        super().__init__(channel=channel, **kwargs)

    # ------------------------------------------------------------------ connection
    def _adopt(self, s: socket.socket) -> None:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _BUF_BYTES)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _BUF_BYTES)
        s.setblocking(False)
        old, self._peer = self._peer, s
        self._partial = b""
        self._out.clear()
        if old is not None:
            old.close()

    def _accept(self) -> None:
        if self._server is None:
            return
        try:
            s, _ = self._server.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        self._adopt(s)

    # ------------------------------------------------------------------ python-can API
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.send_many((msg,))

    def send_many(self, msgs: Any) -> None:
        """Send several frames in one write (a device's multi-frame sample: one system call)."""
        now = time.time()
        rec = b"".join(_REC.pack(
            # the message's own stamp when it has one (a device mock's "due" time, as a timestamping
            # adapter records the frame on the wire), else the time it is sent
            msg.timestamp if msg.timestamp else now, msg.arbitration_id, msg.dlc,
            (_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
            | (_ERR if msg.is_error_frame else 0), bytes(msg.data).ljust(8, b"\0")[:8]) for msg in msgs)
        with self._lock:
            if self._peer is None:
                self._accept()
                if self._peer is None:
                    return  # nobody on the bus
            if len(self._out) + len(rec) > _BUF_BYTES:
                self.overruns += 1  # the peer has not read for seconds: the adapter's buffer is full
                return
            self._out += rec
            self._flush()
            if self._out:
                self._pending.set()  # the flusher thread writes the rest when the socket drains

    def _flush(self) -> None:
        """Write what the socket takes now (call under ``_lock``). Frames wait here, in one buffer,
        rather than one socket buffer entry each (a UNIX socket charges a few hundred bytes of
        kernel memory per write: 24-byte writes would fill its ~200 kB budget in 70 ms)."""
        peer = self._peer
        if peer is None or not self._out:
            return
        try:
            n = peer.send(self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            if self._listen and e.errno in (errno.EPIPE, errno.ECONNRESET):
                self._peer = None  # the client went away; the next one may connect
                self._out.clear()
                peer.close()
                return
            raise can.CanOperationError(f"feelit_pipe {self._path}: send failed: {e}") from e
        del self._out[:n]

    def _flush_loop(self) -> None:
        """Write buffered frames as soon as the peer's socket takes them (no send or receive call
        may come for a while: a device that has finished a burst, a client that only listens)."""
        while not self._closed.is_set():
            if not self._pending.wait(0.1):
                continue
            with self._lock:
                self._flush()
                peer, more = self._peer, bool(self._out)
                if not more:
                    self._pending.clear()
            if more and peer is not None:
                try:
                    select.select([], [peer], [], 0.05)
                except (OSError, ValueError):
                    time.sleep(0.01)
            elif more:
                time.sleep(0.01)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._rx:
            return self._rx.popleft(), False
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._lock:
                if self._peer is None:
                    self._accept()
                self._flush()
            peer = self._peer
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            if peer is None:
                if self._server is None:
                    raise can.CanOperationError(f"feelit_pipe {self._path}: not connected")
                select.select([self._server], [], [], 0.05 if wait is None else min(wait, 0.05))
            else:
                try:
                    r, _, _ = select.select([peer], [], [], wait)
                except (OSError, ValueError):
                    # the sending thread closed this peer (its client went away) after we took it
                    if self._peer is peer and not self._closed.is_set():
                        raise
                    r = [peer]
                if r:
                    try:
                        data = peer.recv(65536)
                    except (BlockingIOError, InterruptedError):
                        data = None
                    except ConnectionResetError:
                        data = b""  # the other end closed with frames of ours unread
                    except OSError as e:
                        if self._peer is not peer or self._closed.is_set():
                            data = b""  # closed under us by the sending thread or by shutdown: the link is gone
                        else:
                            raise can.CanOperationError(f"feelit_pipe {self._path}: receive failed: {e}") from e
                    if data == b"":
                        if self._listen:
                            with self._lock:
                                if self._peer is peer:
                                    self._peer = None
                            peer.close()
                        else:
                            raise can.CanOperationError(f"feelit_pipe {self._path}: the other end closed the link")
                    elif data:
                        self._decode(data)
                        if self._rx:
                            return self._rx.popleft(), False
            if deadline is not None and time.monotonic() >= deadline:
                return None, False

    def _decode(self, data: bytes) -> None:
        buf = self._partial + data
        n = len(buf) // _REC.size * _REC.size
        for ts, arb, dlc, flags, payload in _REC.iter_unpack(buf[:n]):
            self._rx.append(can.Message(timestamp=ts, arbitration_id=arb, is_extended_id=bool(flags & _EXT),
                                        is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR),
                                        dlc=dlc, data=payload[:dlc], channel=self._path))
        self._partial = buf[n:]

    def shutdown(self) -> None:
        self._closed.set()
        super().shutdown()
        with self._lock:
            for s in (self._peer, self._server):
                if s is not None:
                    try:
                        s.close()
                    except OSError:
                        pass
            self._peer = self._server = None
        if self._listen:
            try:
                os.unlink(self._path)
            except OSError:
                pass
