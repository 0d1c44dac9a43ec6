"""Real-time hygiene for the monitor's process: no garbage-collector pause during a probe.

CPython's cyclic garbage collector stops every thread while it runs. Measured on the 2-core
machine (issue 12), a full collection in a ``feelit probe --mock`` client took up to 91 ms and
coincided with ``stale_ft`` aborts ("no force-torque sample for 94 ms"): longer than the 20 ms
staleness limit and than the 100 ms RTDE watchdog. Reference counting frees everything that is
not cyclic, and the monitor loop allocates no cyclic garbage per tick, so pausing the collector
for the few tens of seconds of a probe costs a little memory and nothing else.

:func:`quiet_gc`: collect the young generations once (before anything moves; a few ms), freeze
what survived (start-up objects, a loaded map: never scanned again), and disable the automatic
collector for the block; at the end re-enable it and unfreeze (inside :func:`session_gc`, only when the session ends). The interpreter's thread switch interval is also lowered to
0.5 ms for the block (the default 5 ms lets a busy driver or logger thread keep the interpreter
lock for 5 ms after the monitor's sleep ended). ``bench/bench_monitor.py`` measures the tick gaps
with and without it.
"""
from __future__ import annotations

import contextlib
import gc
import logging
import os
import sys
import threading
import time
from typing import Iterator

__all__ = ["quiet_gc", "SWITCH_INTERVAL_S", "thread_cpu_s", "cpu_share", "rt_thread", "set_rt_priority",
           "ThreadSchedStat", "GapCauses", "session_gc"]

#: the interpreter's thread switch interval during a probe (CPython's default is 5 ms)
SWITCH_INTERVAL_S = 0.0005

log = logging.getLogger(__name__)


@contextlib.contextmanager
def quiet_gc(enabled: bool = True) -> Iterator[None]:
    """No automatic garbage collection inside the block (``enabled=False``: change nothing)."""
    if not enabled:
        yield
        return
    was_enabled = gc.isenabled()
    interval = sys.getswitchinterval()
    sys.setswitchinterval(min(interval, SWITCH_INTERVAL_S))
    t0 = time.perf_counter()
    # the young generations only: a full collection of a large heap (a client that loaded open3d and
    # a map) holds every thread for 0.1-0.5 s, the RTDE watchdog's kicker among them, which then
    # lets the controller stop the program under the resting arm (seen in a test session). What is
    # old is frozen as it is: its garbage waits until the probe ends and the collector runs again
    gc.collect(1)
    gc.freeze()
    gc.disable()
    log.debug("garbage collector paused for the probe (collect + freeze %.1f ms, %d objects frozen)",
              (time.perf_counter() - t0) * 1e3, gc.get_freeze_count())
    try:
        yield
    finally:
        sys.setswitchinterval(interval)
        if _session_depth == 0:
            gc.unfreeze()
        if was_enabled:
            gc.enable()


_session_depth = 0


@contextlib.contextmanager
def session_gc() -> Iterator[None]:
    """Inside the block (a session of probes), what each probe's :func:`quiet_gc` froze stays frozen
    after the probe; at the end of the block it is unfrozen.

    Why: unfrozen at the end of each probe, the whole heap is old again and the collector soon runs
    a full collection of it, at a moment of its choosing between two probes. That holds every
    thread of the client (one full collection of a probe client's heap: 54 ms, bench_monitor.py),
    and with them the arm's state poller (ur_rtde keeps only the latest controller sample: every
    one in that time is lost) and the RTDE watchdog's kicker (10 Hz on a real arm: a 100 ms pause
    and the controller stops the program under the resting arm). Measured on the demo: arm-stream
    gaps 94-120 per log (longest 132-203 ms simulated) before, 82-90 (105-128 ms) after; most of
    what is left is the mock controller's own skipped steps. Frozen objects are never scanned;
    what becomes cyclic garbage among them waits until the session ends."""
    global _session_depth
    _session_depth += 1
    try:
        yield
    finally:
        _session_depth -= 1
        if _session_depth == 0:
            gc.unfreeze()


_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01


def thread_cpu_s() -> dict[str, float]:
    """CPU time (user + system, s) of every thread of this process, by name: Python threads by
    their ``threading`` name, native ones (ur_rtde's C++ threads, open3d's) as ``native:<comm>``
    summed. From ``/proc/self/task/*/stat`` (Linux; elsewhere an empty dict); resolution one
    clock tick (10 ms)."""
    names = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
    out: dict[str, float] = {}
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/stat", "rb") as f:
                line = f.read().decode("ascii", errors="replace")
        except OSError:
            continue  # the thread ended meanwhile
        comm = line[line.index("(") + 1:line.rindex(")")]
        fields = line[line.rindex(")") + 2:].split()
        cpu = (int(fields[11]) + int(fields[12])) * _TICK_S  # utime, stime (stat fields 14 and 15)
        name = names.get(int(tid), f"native:{comm}")
        out[name] = out.get(name, 0.0) + cpu
    return out


def cpu_share(before: dict[str, float], after: dict[str, float], wall_s: float) -> dict[str, float]:
    """Each thread's share of one core (%) between two :func:`thread_cpu_s` snapshots ``wall_s``
    apart, largest first; threads that used nothing are left out."""
    if wall_s <= 0:
        return {}
    d = {k: (v - before.get(k, 0.0)) / wall_s * 100.0 for k, v in after.items()}
    return dict(sorted(((k, round(v, 1)) for k, v in d.items() if v > 0), key=lambda kv: -kv[1]))


_warned: set[str] = set()


def set_rt_priority(native_id: int, priority: int, what: str) -> bool:
    """Run the thread ``native_id`` (0: the calling one) under ``SCHED_FIFO`` at ``priority``
    (1..99; 0 = normal scheduling). Linux; needs CAP_SYS_NICE or an ``rtprio`` limit (as ur_rtde's
    own real-time threads do). Where it is not allowed this logs one warning and returns False:
    the session runs on, at normal priority."""
    try:
        if priority > 0:
            os.sched_setscheduler(native_id, os.SCHED_FIFO, os.sched_param(priority))
        else:
            os.sched_setscheduler(native_id, os.SCHED_OTHER, os.sched_param(0))
        return True
    except (OSError, AttributeError) as e:
        if what not in _warned:  # once per thread role and process, not once per probe
            _warned.add(what)
            log.warning("%s: real-time priority %d not set (%s): it runs at normal priority; allow it with an "
                        "rtprio limit (e.g. /etc/security/limits.d) or set safety.rt_priority = 0", what, priority, e)
        return False


@contextlib.contextmanager
def rt_thread(priority: int, what: str = "probe monitor") -> Iterator[bool]:
    """The calling thread under ``SCHED_FIFO`` at ``priority`` inside the block, its previous
    policy after (``priority`` 0: change nothing). Yields whether the priority was set.

    Why: on a loaded host the scheduler may leave the monitor waiting for a core for tens of ms
    (a busy process per core is enough); a real-time thread preempts them. Its loop sleeps every
    period, so it never starves the host (and Linux caps real-time threads at 95 % of a core)."""
    if priority <= 0:
        yield False
        return
    try:
        old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
    except (OSError, AttributeError):
        yield False
        return
    ok = set_rt_priority(0, priority, what)
    try:
        yield ok
    finally:
        if ok:
            try:
                os.sched_setscheduler(0, old_policy, old_param)
            except OSError:
                log.warning("%s: could not restore the thread's scheduling policy", what)



class ThreadSchedStat:
    """The calling thread's scheduler accounting, from Linux's ``/proc/thread-self/schedstat``:
    nanoseconds it ran on a CPU and nanoseconds it was runnable but waited for one (the OS gave the
    core to another process or thread). A thread that waits for the interpreter lock sleeps on a
    condition variable, so it shows in neither. Read with one ``pread`` (about 2 us).

    :attr:`available` is False where the file does not exist (not Linux, no ``CONFIG_SCHED_INFO``);
    :meth:`read` then returns None."""

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except (OSError, AttributeError):
            self._fd = None
        if self._fd is not None and self.read() is None:
            self.close()

    @property
    def available(self) -> bool:
        return self._fd is not None

    def read(self) -> tuple[int, int] | None:
        """``(on_cpu_ns, runqueue_wait_ns)`` since the thread started, or None."""
        fd = self._fd
        if fd is None:
            return None
        try:
            f = os.pread(fd, 96, 0).split()
            return int(f[0]), int(f[1])
        except (OSError, ValueError, IndexError):
            return None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class GapCauses:
    """Where the time between two monitor ticks went.

    A gap (wake-up to wake-up) is the loop's **work** (from one wake-up to the next sleep: the
    tick's checks and commands, and whatever the phase does between ticks) plus its **sleep**. Each
    part is split with :class:`ThreadSchedStat` readings at both ends into the monitor's own CPU
    time, its **OS wait** (runnable, not given a core: another process, or a thread of higher
    priority) and the rest. The rest of the sleep beyond the period is the **lock wait**: the
    monitor was woken but another thread of this process held the interpreter lock (running, or
    itself preempted), plus the timer's latency (tens of microseconds). The rest of the work is
    **blocked**: a command waiting for the controller's reply, or the lock taken away inside the
    tick. Allocation-free per tick (ints only)."""

    def __init__(self, period_s: float) -> None:
        self.period_ns = int(period_s * 1e9)
        self.max_os_wait_ns = 0  #: the most OS wait in one gap
        self.max_lock_wait_ns = 0  #: the longest lock wait after one sleep
        self.max_blocked_ns = 0  #: the longest blocked time in one work span
        self.os_wait_ns = 0  #: summed over every gap
        self.lock_wait_ns = 0  #: summed over every sleep
        #: the longest gap's parts (ns): gap, work CPU, work OS wait, blocked, sleep OS wait, lock wait
        self.longest = (0, 0, 0, 0, 0, 0)
        self._woke: tuple[int, int, int] | None = None  # (t, cpu, os) at the last wake-up
        self._slept: tuple[int, int, int] | None = None  # ... when the last sleep started

    def before_sleep(self, now_ns: int, sched: tuple[int, int] | None) -> None:
        self._slept = None if sched is None else (now_ns, sched[0], sched[1])

    def after_wake(self, now_ns: int, sched: tuple[int, int] | None, slept_flag: bool = True) -> None:
        """The monitor woke (``slept_flag``) or ran a round of checks without sleeping (``False``, right
        after :meth:`before_sleep` with the same reading: no period is subtracted, the gap is work)."""
        woke, slept = self._woke, self._slept
        self._woke = None if sched is None else (now_ns, sched[0], sched[1])
        self._slept = None
        if woke is None or slept is None or sched is None or not woke[0] <= slept[0] <= now_ns:
            return
        w_cpu, w_os = slept[1] - woke[1], slept[2] - woke[2]
        blocked = slept[0] - woke[0] - w_cpu - w_os
        s_cpu, s_os = sched[0] - slept[1], sched[1] - slept[2]
        lock = now_ns - slept[0] - (self.period_ns if slept_flag else 0) - s_cpu - s_os
        blocked, lock = max(blocked, 0), max(lock, 0)
        os_wait = w_os + s_os
        self.os_wait_ns += os_wait
        self.lock_wait_ns += lock
        self.max_os_wait_ns = max(self.max_os_wait_ns, os_wait)
        self.max_lock_wait_ns = max(self.max_lock_wait_ns, lock)
        self.max_blocked_ns = max(self.max_blocked_ns, blocked)
        gap = now_ns - woke[0]
        if gap > self.longest[0]:
            self.longest = (gap, w_cpu + s_cpu, w_os, blocked, s_os, lock)

    def summary_ms(self) -> dict[str, float]:
        """The figures in ms (0.01 ms), for the probe's metadata (``loop_gap_causes_ms``)."""
        g, cpu, w_os, blocked, s_os, lock = (round(v * 1e-6, 2) for v in self.longest)
        return {"longest_gap": g, "longest_gap_cpu": cpu, "longest_gap_os_wait": round(w_os + s_os, 2),
                "longest_gap_blocked": blocked, "longest_gap_lock_wait": lock,
                "max_os_wait": round(self.max_os_wait_ns * 1e-6, 2),
                "max_lock_wait": round(self.max_lock_wait_ns * 1e-6, 2),
                "max_blocked": round(self.max_blocked_ns * 1e-6, 2),
                "total_os_wait": round(self.os_wait_ns * 1e-6, 2),
                "total_lock_wait": round(self.lock_wait_ns * 1e-6, 2)}
