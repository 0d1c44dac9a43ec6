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
