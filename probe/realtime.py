"""Real-time hygiene for the monitor's process: no garbage-collector pause during a probe.

CPython's cyclic garbage collector stops every thread while it runs. Measured on the 2-core
machine (issue 12), a full collection in a ``feelit probe --mock`` client took up to 91 ms and
coincided with ``stale_ft`` aborts ("no force-torque sample for 94 ms"): longer than the 20 ms
staleness limit and than the 100 ms RTDE watchdog. Reference counting frees everything that is
not cyclic, and the monitor loop allocates no cyclic garbage per tick, so pausing the collector
for the few tens of seconds of a probe costs a little memory and nothing else.

:func:`quiet_gc`: collect the young generations once (before anything moves; a few ms), freeze
what survived (start-up objects, a loaded map: never scanned again), and disable the automatic
collector for the block; at the end re-enable it and unfreeze. The interpreter's thread switch interval is also lowered to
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

__all__ = ["quiet_gc", "SWITCH_INTERVAL_S", "thread_cpu_s", "cpu_share", "rt_thread", "set_rt_priority"]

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
        gc.unfreeze()
        if was_enabled:
            gc.enable()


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

