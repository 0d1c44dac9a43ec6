"""URArm (through ur_rtde 1.6.5) against the mock UR controller's RTDE fault injection.

Real time, about a second per test. Faults that can break ur_rtde's own parser run the
client in a subprocess: what matters is what the client *process* does (raise a typed
error, or die), never that it hangs or keeps going on a broken stream.
"""
from __future__ import annotations

import math
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rtde_control")

from drivers.errors import ConnectionLost  # noqa: E402
from drivers.ur import URArm  # noqa: E402
from mock_hw.faults import Faults  # noqa: E402
from mock_hw.ur_controller import MockURController  # noqa: E402
from mock_hw.ur_kinematic import KinematicWorld  # noqa: E402
from loopback import free_ur_host  # noqa: E402

_ROOT = Path(__file__).resolve().parents[2]
DOWN = (math.pi, 0.0, 0.0)
STEP_S = 0.002  # one control step at 500 Hz (the mock's timestamps are exact multiples of it)
#: the subprocess client's staleness limit (real s): well above the stalls a loaded 2-core host
#: shows while the client connects (0.3 s was seen to trip), well under its 2 s watch
CLIENT_STALE_S = 0.6


def host(n: int) -> str:
    """A loopback address of its own with the UR ports free (``n`` only tells the calls apart)."""
    return free_ur_host()


def _steps(states) -> np.ndarray:
    t = np.array([s.device_time_s for s in states])
    return np.round(np.diff(t) / STEP_S).astype(int)


def test_dropped_packages_are_counted_as_gaps():
    h = host(60)
    with MockURController(h, world=KinematicWorld()) as ctl:
        with URArm(h) as arm:
            arm.wait_for_state(arm.state().seq + 5)
            prev = arm.state()
            with arm.subscribe() as sub:
                d0 = arm.health().drops
                ctl.faults.drop(7)
                deadline = time.monotonic() + 3.0
                while ctl.stats()["packages_dropped"] < 7 and time.monotonic() < deadline:
                    time.sleep(0.01)
                arm.wait_for_state(arm.state().seq + 20, timeout_s=2.0)  # well past the gap
                ctl.freeze_stream()  # nothing published while the counters are compared
                time.sleep(0.05)
                d1 = arm.health().drops
                states = sub.drain()
                ctl.freeze_stream(False)
            st = ctl.stats()
            assert st["packages_dropped"] == 7 and st["faults_injected"] == {"drop": 7}
            if states[0].seq == prev.seq + 1:
                states = [prev, *states]
            steps = _steps(states)
            # the skipped packages are one timestamp jump of 8 steps (more if the poller also missed
            # the sample next to it); a loaded host may add other gaps, which the counter includes too
            assert steps.max() >= 8, steps
            # every injected drop is counted; nothing is counted that the stream does not show (the
            # first subscribed state's gap may fall on either side of the d0 read)
            assert 7 <= d1 - d0 <= int(np.sum(steps - 1)), (d1 - d0, steps)


@pytest.mark.parametrize("how", ["freeze_stream", "silence"])
def test_silent_stream_is_connection_lost_not_a_hang(how):
    # sockets stay open and ur_rtde still reports "connected": only the driver's staleness limit
    # can tell (drivers/ur.py _StatePoller); freeze_stream until resumed, the silence fault for 1 s
    h = host(61 if how == "freeze_stream" else 62)
    with MockURController(h, world=KinematicWorld()) as ctl:
        arm = URArm(h, stale_after_s=0.3)
        try:
            arm.connect()
            seq = arm.state().seq
            ctl.freeze_stream() if how == "freeze_stream" else ctl.silence(1.0)
            t0 = time.monotonic()
            with pytest.raises(ConnectionLost, match="no RTDE sample"):
                while time.monotonic() - t0 < 2.0:
                    arm.state()
                    time.sleep(0.005)
            waited = time.monotonic() - t0
            # 0.3 s limit from the last sample, checked every 0.2 ms once 20 ms passed without one; the
            # last sample may precede t0 by a period (2 ms) plus the fault request's round trip to the
            # mock's process (a few ms: 0.296 s was seen), hence 20 ms below; 0.6 s of slack for load above
            assert 0.28 <= waited < 0.9
            ctl.freeze_stream(False) if how == "freeze_stream" else ctl.silence(0)
            time.sleep(0.05)
            with pytest.raises(ConnectionLost):  # sticky: the stream coming back does not revive this URArm
                arm.wait_for_state(seq, 0.2)
            with pytest.raises(ConnectionLost):
                arm.move_linear(arm._poller.latest.tcp_pose, 0.1, 1.0)
            assert ctl.stats()["faults_injected"].get("silence", 0) == (0 if how == "freeze_stream" else 2)
        finally:
            arm.close()


_CLIENT = textwrap.dedent("""
    import sys, time
    STALE_S = float(sys.argv[2])
    MOVE = len(sys.argv) > 3 and sys.argv[3] == "move"
    from drivers.errors import DriverError
    from drivers.ur import URArm
    arm = URArm(sys.argv[1], stale_after_s=STALE_S)
    arm.connect()
    arm.wait_for_state(arm.state().seq + 5)
    print("ready", flush=True)
    sys.stdin.readline()  # the test injected the fault
    t0 = time.monotonic()
    odd = 0
    try:
        if MOVE:  # a 10 mm moveL through the control interface (1.1 s when it works)
            time.sleep(0.1)
            p = arm.state().tcp_pose
            arm.move_linear((p[0] + 0.01, *p[1:]), 0.1, 1.0)
            print(f"moved after {time.monotonic() - t0:.3f} s", flush=True)
            sys.exit(0)
        else:
            while time.monotonic() - t0 < 2.0:
                s = arm.state()
                odd += s.robot_mode != 7 or s.safety_mode != 1
                time.sleep(0.002)
        print(f"no error after {time.monotonic() - t0:.3f} s, {odd} odd states", flush=True)
        code = 1
    except DriverError as e:
        print(f"raised {type(e).__name__} after {time.monotonic() - t0:.3f} s ({odd} odd states): {e}",
              flush=True)
        code = 0
    t1 = time.monotonic()
    arm.close()
    print(f"closed in {time.monotonic() - t1:.3f} s", flush=True)
    sys.exit(code)
""")


def _client_against_fault(h: str, inject, mode: str = "state") -> tuple[int, str]:
    """Run URArm in a subprocess against the mock on ``h``; inject the fault once it streams."""
    p = subprocess.Popen([sys.executable, "-c", _CLIENT, h, str(CLIENT_STALE_S), mode], cwd=_ROOT,
                         stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        assert line.strip() == "ready", (line, p.stderr.read() if p.poll() is not None else "")
        inject()
        p.stdin.write("go\n")
        p.stdin.flush()
        out, err = p.communicate(timeout=15)  # 2 s of watching plus close: a hang fails here
        print(f"client exit {p.returncode}: {(out + err).strip()[-300:]}")
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    return p.returncode, out + err


@pytest.mark.parametrize("fault,n,seed", [("garbage", 64, 0), ("garbage", 64, 1), ("garbage", 2000, 4),
                                          ("drop_bytes", 5, 0)])
def test_broken_framing_never_hangs_the_client(fault, n, seed):
    """Observed with ur_rtde 1.6.5: after random bytes, or a package cut short, its parser has lost
    the packet boundaries and does not find them again (no resync). Depending on the bytes its
    receive thread then stops publishing while isConnected() stays True, and/or later takes a random
    size for a vector and dies (std::length_error -> SIGABRT; a size under 3 -> SIGSEGV). So the
    client gets ConnectionLost from URArm's staleness limit, quickly; or the process is killed by
    the signal (before or after that). Never: a hang, or carrying on without an error."""
    h = host({0: 63, 1: 64, 4: 67}[seed] if fault == "garbage" else 68)
    with MockURController(h, world=KinematicWorld(), faults=Faults(seed=seed),
                          fault_variable="actual_TCP_pose") as ctl:
        rc, out = _client_against_fault(h, lambda: getattr(ctl.faults, fault)(n))
        assert ctl.stats()["packages_damaged"] == 1
    if "raised " in out:
        assert "raised ConnectionLost" in out, out
        t_raise = float(out.split("raised ConnectionLost after ")[1].split(" s")[0])
        assert t_raise < CLIENT_STALE_S + 1.0, out  # the limit plus 1 s of slack for a loaded host
    if rc < 0:
        assert -rc in (signal.SIGSEGV, signal.SIGABRT), out
    else:
        assert rc == 0 and "closed in" in out, out


def test_package_with_a_wrong_size_kills_the_ur_rtde_client():
    """Observed with ur_rtde 1.6.5: a data package whose size field says 3 (a header alone) makes
    its receive thread read a byte of an empty buffer -- the client process dies of SIGSEGV at once.
    No driver code runs after that; the controller's own RTDE watchdog (URArm(watchdog_hz=...))
    is what stops a moving arm. This test pins the behaviour so a ur_rtde upgrade that changes it
    is noticed (docs/ur.md, "Faults")."""
    h = host(65)
    with MockURController(h, world=KinematicWorld(), fault_variable="actual_TCP_pose") as ctl:
        rc, out = _client_against_fault(h, lambda: ctl.faults.corrupt(1))
        assert ctl.stats()["packages_damaged"] == 1
    assert rc == -signal.SIGSEGV, out


def test_broken_control_connection_fails_the_command_not_hangs():
    """The same garbage on ur_rtde's *control* interface connection (fault_variable picks the recipe
    with the script's handshake register). Observed with ur_rtde 1.6.5: the command's "done" never
    arrives, ur_rtde gives up after about a second (it then tries to reconnect and re-upload its
    script, and fails), and URArm raises a DriverError from the moveL. As above, what the parser
    does next depends on the bytes after the garbage: the process may also be killed, or (not seen,
    but possible) the parser lands on a boundary again and the move simply works. Never a hang."""
    h = host(74)
    with MockURController(h, world=KinematicWorld(), faults=Faults(seed=0),
                          fault_variable="output_int_register_0") as ctl:
        rc, out = _client_against_fault(h, lambda: ctl.faults.garbage(64), mode="move")
        assert ctl.stats()["packages_damaged"] == 1
    if rc < 0:
        assert -rc in (signal.SIGSEGV, signal.SIGABRT), out
        return
    assert rc == 0 and ("raised " in out or "moved after" in out), out
    t_end = float(out.split(" after ")[1].split(" s")[0])
    assert t_end < 5.0, out  # ~1 s observed; a hang would be the 15 s communicate() timeout
    if "raised " in out:
        assert float(out.split("closed in ")[1].split(" s")[0]) < 5.0, out


def test_stop_after_the_controller_died_returns_in_bounded_time():
    """The controller process is killed right after a speed command, before the state stream's
    staleness limit can tell: ur_rtde then retries its connection inside a stop command for tens of
    seconds (over 40 s measured). The abort path's stop_linear raises ConnectionLost within
    STOP_TIMEOUT_S (the link given up), stop() and close() return, and every later command is
    ConnectionLost at once. The bound allows 3 s for a loaded host."""
    import os
    import threading

    from drivers.ur import STOP_TIMEOUT_S

    h = host(63)
    ctl = MockURController(h, world=KinematicWorld()).start()
    arm = URArm(h, stale_after_s=5.0)  # the stream's own limit must not be what ends the stop
    try:
        arm.connect()
        arm.speed_linear((0.0, 0.0, -0.005, 0.0, 0.0, 0.0), 0.2)
        os.kill(ctl._child._proc.pid, signal.SIGKILL)
        done = threading.Event()
        took: list[float] = []

        errors: list[BaseException] = []

        def stop_and_close():
            t0 = time.monotonic()
            try:  # the probe's abort path: stopL, then forceModeStop (probe.routine._Runner.safe_stop)
                arm.stop_linear(0.5)
            except ConnectionLost as e:
                errors.append(e)
            took.append(time.monotonic() - t0)
            arm.stop()
            arm.close()
            took.append(time.monotonic() - t0)
            done.set()

        threading.Thread(target=stop_and_close, daemon=True).start()
        assert done.wait(STOP_TIMEOUT_S * 2 + 10), "stop/close hung on a dead controller"
        assert took[0] < STOP_TIMEOUT_S + 3.0, took
        # the stop either failed on the link at once or was given up after the bound: ConnectionLost
        assert len(errors) == 1, "stopL on a dead controller returned as if it had stopped the arm"
        with pytest.raises(ConnectionLost):
            arm.speed_linear((0.0, 0.0, -0.005, 0.0, 0.0, 0.0), 0.2)
    finally:
        ctl.close()
