"""A whole mock work cell in one child process: contact world, UR controller, F/T sensor.

``feelit demo`` and ``feelit probe --mock`` drive *real* drivers against it:
``drivers.ur.URArm`` (ur_rtde's own clients) connects to the mock controller on a
loopback address, and ``drivers.rft_can.RFTSensor`` opens the mock RFT on a python-can
bus (``virtual`` by default, or python-can's ``slcan`` through a mock USB-CAN adapter on a
pseudo-terminal). Both mocks read and drive one :class:`~mock_hw.world.ContactWorld`.

Why a child process: ur_rtde's Python constructors hold the GIL while they
connect and handshake, so a controller served by threads of the client's own
process would deadlock them (see :class:`mock_hw.ur_controller.MockURController`).
The F/T mock must read the same world. Three ways (``RigConfig.ft_link``):

* ``"pipe"`` (default): the mock RFT runs in the child, like the controller, and talks to
  the client over :class:`mock_hw.canpipe.PipeBus` (``can:feelit_pipe:PATH``, a UNIX socket
  with a CAN adapter's buffering). The device keeps its rate however busy the client is:
  when the client's reader is late, the frames wait in the socket and arrive as a burst,
  which the driver stamps back at the nominal period, as with a real adapter.
* ``"virtual"``: the child publishes what the sensor measures
  (``world.ft_wrench()``, at the sensor rate) into a small shared-memory slot;
  the mock RFT runs in the parent on python-can's in-process ``virtual`` bus
  and streams that. Cheap, but the mock device then shares the client's interpreter lock:
  a busy client (a plan, a map update) starves it, and the log shows sensor gaps that a
  real sensor would not have.
* ``"slcan"``: the mock RFT runs in the child behind a mock SLCAN USB-CAN
  adapter on a pseudo-terminal, so the CAN link crosses the process boundary
  the way a USB adapter does (python-can's ``slcan`` reads one byte per call:
  about a third of a core at 2,000 frames/s, see the drivers' figures).

Time: a :class:`~mock_hw.clock.ScaledClock` created before the fork is shared by
both processes (the monotonic clock is system-wide), so the rig and the drivers
stamp on one simulated timeline running ``speed`` times faster than real time.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import shutil
import sys
import threading
from dataclasses import dataclass
from typing import Any

from .clock import ScaledClock
from .forked import ForkedChild
from .world import ContactWorld, Patch, WorldConfig

__all__ = ["RigConfig", "MockRig"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RigConfig:
    """What the mock cell is made of."""

    host: str = "127.0.0.2"  #: loopback address of the mock UR controller
    #: the contact world's materials (e.g. ``mock_hw.scene.record_world_patches`` of the map's scene);
    #: none: a uniform surface (``WorldConfig``'s default friction)
    patches: tuple[Patch, ...] = ()
    #: height of the surface in the base frame (m): a scene's ``table_z_m``
    surface_z_m: float = 0.0
    seed: int = 0
    #: simulated seconds per real second (both processes share the clock)
    speed: float = 1.0
    #: the RFT's output rate (Hz); every sample is two CAN frames
    ft_rate_hz: int = 1000
    #: "pipe" (mock RFT in the child, a UNIX-socket CAN link), "virtual" (python-can virtual bus in
    #: this process) or "slcan" (mock adapter on a pty, mock RFT in the child)
    ft_link: str = "pipe"
    remote_control: bool = True


class _SharedWrench:
    """A seqlock-protected slot of six float64 in shared memory (one writer, many readers)."""

    def __init__(self) -> None:
        self._a = mp.get_context("fork").RawArray("d", 7)  # [seq, fx, fy, fz, tx, ty, tz]

    def write(self, w: Any) -> None:
        a = self._a
        a[0] += 1.0  # odd: being written
        a[1:7] = [float(v) for v in w]
        a[0] += 1.0

    def read(self) -> tuple[float, ...]:
        a = self._a
        for _ in range(1000):
            s0 = a[0]
            v = tuple(a[1:7])
            if s0 == a[0] and int(s0) % 2 == 0:
                return v
        return tuple(a[1:7])  # the writer died mid-write: a torn value beats a hung sensor thread


def _publish_wrench(world: ContactWorld, slot: _SharedWrench, clock: ScaledClock, rate_hz: float,
                    stop: threading.Event) -> None:
    period_s = 1.0 / rate_hz
    while not stop.is_set():
        slot.write(world.ft_wrench())
        clock.sleep(period_s)


def _child(conn: Any, cfg: RigConfig, clock: ScaledClock, slot: _SharedWrench) -> None:
    from .rft import pipe_rft, slcan_rft
    from .ur_controller import URControllerCore

    import gc

    gc.freeze()  # the parent's objects (ur_rtde's among them) must never be finalised in this child
    # the controller's tick and the sensor's stream share this interpreter: a thread that wakes for
    # its period gets the lock within 0.5 ms rather than CPython's default 5 ms
    sys.setswitchinterval(0.0005)
    logging.getLogger().handlers.clear()  # the parent prints; the child logs only warnings to stderr
    logging.basicConfig(level=logging.WARNING, format="mock-rig %(levelname)s %(name)s: %(message)s")
    try:
        world = ContactWorld(WorldConfig(surface_z_m=cfg.surface_z_m, patches=cfg.patches), seed=cfg.seed, start_ns=clock.monotonic_ns())
        ctl = URControllerCore(host=cfg.host, world=world, clock=clock, remote_control=cfg.remote_control).start()
        stop = threading.Event()
        rft = None
        if cfg.ft_link == "slcan":
            rft = slcan_rft(world.ft_wrench, clock=clock, rate_hz=cfg.ft_rate_hz).start()
        elif cfg.ft_link == "pipe":
            import tempfile

            sock_dir = tempfile.mkdtemp(prefix="feelit-rig-")
            rft = pipe_rft(os.path.join(sock_dir, "rft.sock"), world.ft_wrench, clock=clock,
                           rate_hz=cfg.ft_rate_hz).start()
        else:
            threading.Thread(target=_publish_wrench, args=(world, slot, clock, float(cfg.ft_rate_hz), stop),
                             name="rig-wrench", daemon=True).start()
    except BaseException as e:
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    link = "" if rft is None else (rft.transport.channel if cfg.ft_link == "pipe" else rft.transport.path)
    conn.send(("ok", link))
    try:
        while True:
            try:
                req = conn.recv()
            except (EOFError, OSError):
                break
            if req[0] == "close":
                break
            try:
                target, name, args, kw = req
                obj = {"world": world, "controller": ctl, "ft": rft}[target]
                if obj is None:
                    raise ValueError(f"no {target} in the child (ft_link={cfg.ft_link!r})")
                if target == "world":
                    with ctl._lock:
                        value = getattr(obj, name)(*args, **kw)
                else:
                    value = getattr(obj, name)(*args, **kw)
                conn.send(("ok", value))
            except Exception as e:
                conn.send(("error", f"{type(e).__name__}: {e}"))
    finally:
        stop.set()
        if rft is not None:
            rft.stop()
            if cfg.ft_link == "pipe":
                shutil.rmtree(os.path.dirname(rft.transport.channel), ignore_errors=True)
        ctl.close()
        try:
            conn.send(("closed", None))
        except OSError:
            pass


class MockRig:
    """Start with ``with MockRig(RigConfig(...)) as rig:``; then connect ``URArm(rig.robot_host,
    clock=rig.clock)`` and ``open_ft(rig.ft_spec, clock=rig.clock, sleep_after_open=0)``.

    :meth:`call` reaches the child's objects for fault injection and ground truth,
    e.g. ``rig.call("world", "tcp_pose")``, ``rig.call("controller", "protective_stop")``,
    ``rig.ft_mock.silence(0.1)`` (the mock RFT of the virtual link lives in this process;
    on the pipe and slcan links it is ``rig.call("ft", "silence", 0.1)``).
    """

    def __init__(self, config: RigConfig | None = None) -> None:
        self.config = config or RigConfig()
        if not self.config.host.startswith("127."):
            raise ValueError(f"the mock rig serves loopback addresses only (127.x.y.z), got {self.config.host!r}")
        self.clock = ScaledClock(self.config.speed)
        if self.config.ft_link not in ("pipe", "virtual", "slcan"):
            raise ValueError(f"ft_link must be 'pipe', 'virtual' or 'slcan', got {self.config.ft_link!r}")
        self.ft_port = ""
        self._slot = _SharedWrench()
        self._rft: Any = None  # the parent-side mock RFT (virtual link)
        self._child = ForkedChild(_child, (self.config, self.clock, self._slot), f"mock rig on {self.config.host}")

    @property
    def robot_host(self) -> str:
        return self.config.host

    @property
    def watchdog_hz(self) -> float:
        """The RTDE watchdog rate for a client of this cell (controller time): 2 Hz of real time,
        i.e. ``2 / speed`` on the scaled clock (at least 1 Hz, ur_rtde's lowest). Looser than a
        real arm's 10 Hz because a shared 2-core test machine stalls threads for a long time: at
        4 Hz a run beside two busy benchmark jobs saw a 266 ms gap in the kicks and the watchdog
        stopped the program mid-probe."""
        return max(1.0, 2.0 / self.config.speed)

    @property
    def ft_spec(self) -> str:
        """The ``open_ft`` address of the mock RFT."""
        if self.config.ft_link == "slcan":
            return f"can:slcan:{self.ft_port}@1000000"
        if self.config.ft_link == "pipe":
            return f"can:feelit_pipe:{self.ft_port}"
        return f"can:virtual:{self._channel}"

    @property
    def _channel(self) -> str:
        return f"feelit-rig-{self.config.host}"

    @property
    def ft_mock(self) -> Any:
        """The mock RFT (``mock_hw.rft.MockRFT``) in this process (virtual link only), for fault injection."""
        return self._rft

    def start(self) -> "MockRig":
        self.ft_port = self._child.start(30.0)
        if self.config.ft_link == "virtual":
            from .rft import virtual_rft

            try:
                self._rft = virtual_rft(self._channel, self._slot.read, clock=self.clock,
                                        rate_hz=self.config.ft_rate_hz).start()
            except BaseException:
                self.close()
                raise
        log.info("mock rig: UR controller on %s, RFT on %s, %.1fx real time", self.robot_host, self.ft_spec,
                 self.config.speed)
        return self

    def call(self, target: str, name: str, *args: Any, **kw: Any) -> Any:
        """Call ``name`` on the child's ``world``, ``controller`` or ``ft`` (mock RFT, pipe and slcan links)."""
        return self._child.request(target, name, args, kw)

    def close(self) -> None:
        if self._rft is not None:
            self._rft.stop()
            self._rft = None
        self._child.close()

    def __enter__(self) -> "MockRig":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

