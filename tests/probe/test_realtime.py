"""probe.realtime.quiet_gc: no automatic collection inside, the previous state after."""
import gc
import sys

from probe.realtime import SWITCH_INTERVAL_S, quiet_gc


def test_quiet_gc_pauses_the_collector_and_restores_everything():
    assert gc.isenabled()
    interval = sys.getswitchinterval()
    with quiet_gc():
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        assert sys.getswitchinterval() <= SWITCH_INTERVAL_S
        before = gc.get_count()[0]
        junk = [[i] for i in range(5000)]  # far past the gen-0 threshold: no collection may run
        assert gc.get_count()[0] >= before + 5000 - 100
        del junk
    assert gc.isenabled() and gc.get_freeze_count() == 0 and sys.getswitchinterval() == interval


def test_quiet_gc_disabled_changes_nothing():
    with quiet_gc(enabled=False):
        assert gc.isenabled() and gc.get_freeze_count() == 0


def test_thread_cpu_names_the_thread_that_burnt_it():
    """A named thread that spins for 0.3 s of its own CPU time shows up under its name with at least
    0.25 s (the kernel counts in 10 ms ticks; the spin is measured in the thread's own CPU time, so a
    loaded host that deschedules it changes nothing), and its share is the largest but the spin's."""
    import threading
    import time

    from probe.realtime import cpu_share, thread_cpu_s

    spun, release = threading.Event(), threading.Event()

    def spin():
        t0 = time.thread_time()
        while time.thread_time() - t0 < 0.3:
            pass
        spun.set()
        release.wait(10)

    before, w0 = thread_cpu_s(), time.monotonic()
    t = threading.Thread(target=spin, name="test-spinner")
    t.start()
    try:
        assert spun.wait(30)
        after = thread_cpu_s()
        wall = time.monotonic() - w0
    finally:
        release.set()
        t.join()
    assert after["test-spinner"] >= 0.25
    share = cpu_share(before, after, wall)
    assert next(iter(share)) == "test-spinner"  # largest first
    assert share["test-spinner"] == round(after["test-spinner"] / wall * 100, 1)
    assert "test-spinner" not in thread_cpu_s()  # gone with the thread


def test_rt_thread_sets_fifo_and_restores_the_policy():
    """Inside: SCHED_FIFO at the priority, where the OS allows it (root or an rtprio limit; where it
    does not, the block runs unchanged and says so); after: the thread's previous policy, always."""
    import os

    from probe.realtime import rt_thread

    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    with rt_thread(10, "test thread") as ok:
        now = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        assert now == ((os.SCHED_FIFO, 10) if ok else before)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    with rt_thread(0) as ok:
        assert not ok and (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


def test_gap_causes_splits_a_gap_into_its_parts():
    """Synthetic schedstat readings (ns): the parts are the differences worked out by hand."""
    from probe.realtime import GapCauses

    ms = 1_000_000
    c = GapCauses(0.002)
    c.after_wake(0, (0, 0))  # the first wake-up only sets the reference
    c.before_sleep(3 * ms // 10, (2 * ms // 10, ms // 20))  # work 0.3 ms: 0.2 CPU, 0.05 OS, 0.05 blocked
    c.after_wake(73 * ms // 10, (ms // 4, ms + ms // 20))  # slept 7 ms: 2 period, 0.05 CPU, 1 OS, 3.95 lock
    s = c.summary_ms()
    assert s["longest_gap"] == 7.3 and s["longest_gap_cpu"] == 0.25
    assert s["longest_gap_os_wait"] == 1.05 and s["longest_gap_blocked"] == 0.05
    assert s["longest_gap_lock_wait"] == 3.95 and s["max_lock_wait"] == 3.95
    # a round of checks without a sleep (between two controller commands): the gap since the last
    # wake-up is all work; here 7.4 ms of which 0.1 CPU and 0.3 OS wait, so 7.0 blocked in a command
    t1 = 73 * ms // 10 + 74 * ms // 10
    reading = (ms // 4 + ms // 10, ms + ms // 20 + 3 * ms // 10)
    c.before_sleep(t1, reading)
    c.after_wake(t1, reading, slept_flag=False)
    s = c.summary_ms()
    assert s["longest_gap"] == 7.4 and s["longest_gap_blocked"] == 7.0 and s["longest_gap_lock_wait"] == 0.0
    assert s["longest_gap_os_wait"] == 0.3 and s["max_blocked"] == 7.0
    # a missing reading (no schedstat) skips that gap instead of attributing it wrongly
    c.before_sleep(16 * ms, None)
    c.after_wake(100 * ms, (ms, 2 * ms))
    assert c.summary_ms()["longest_gap"] == 7.4


def test_gap_causes_sees_another_thread_holding_the_interpreter_lock():
    """A thread inside one long C call (``sum`` over a range never releases the lock) while a
    2 ms loop sleeps: the loop's wake-up waits for the call to end, and that wait is counted as lock
    wait, not OS wait, even on a loaded host (the waiter sleeps on the lock, it is not runnable). The
    timer fires at most one period into the hold, so at least hold - 2 ms of it is seen; half the
    hold is asserted to leave room for the loop being mid-tick when the hold starts."""
    import threading
    import time

    import pytest

    from probe.realtime import GapCauses, ThreadSchedStat

    sched = ThreadSchedStat()
    if not sched.available:
        pytest.skip("no /proc/thread-self/schedstat on this OS")
    hold = {}
    go = threading.Event()

    def holder():
        go.wait(10)
        t0 = time.perf_counter()
        sum(range(4_000_000))
        hold["s"] = time.perf_counter() - t0

    t = threading.Thread(target=holder)
    t.start()
    c = GapCauses(0.002)
    c.after_wake(time.monotonic_ns(), sched.read())
    end = time.monotonic() + 10
    go.set()
    while "s" not in hold and time.monotonic() < end:
        c.before_sleep(time.monotonic_ns(), sched.read())
        time.sleep(0.002)
        c.after_wake(time.monotonic_ns(), sched.read())
    t.join()
    sched.close()
    assert hold["s"] > 0.02, "the call was too short to show anything"
    assert c.max_lock_wait_ns >= 0.5 * hold["s"] * 1e9


def test_session_gc_keeps_the_probes_frozen_objects_frozen_until_it_ends():
    """Inside session_gc, a probe's quiet_gc leaves what it froze frozen (no full collection of the
    whole heap between two probes); the session's end unfreezes it all."""
    import gc

    from probe.realtime import session_gc

    gc.unfreeze()
    with session_gc():
        with quiet_gc():
            n = gc.get_freeze_count()
        # (a few frozen objects are freed by reference counting meanwhile: the context managers' frames)
        assert gc.isenabled() and n > 1000 and gc.get_freeze_count() > n - 100
        with quiet_gc():
            pass
        assert gc.get_freeze_count() > n - 100
    assert gc.get_freeze_count() == 0
