"""mock_hw.canpipe.PipeBus: the mock cell's cross-process CAN link, through python-can's own API."""
from __future__ import annotations

import os
import time

import can
import pytest

from mock_hw.canpipe import PipeBus


@pytest.fixture
def link(tmp_path):
    path = str(tmp_path / "link.sock")
    dev = PipeBus(path, listen=True)
    cli = can.Bus(interface="feelit_pipe", channel=path)  # the plugin entry point, as open_ft opens it
    yield dev, cli
    cli.shutdown()
    dev.shutdown()


def test_frames_cross_with_every_field(link):
    dev, cli = link
    sent = [can.Message(arbitration_id=0x1B, data=b"\x01\x02\x03", is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDEF, data=bytes(range(8)), is_extended_id=True),
            can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=4, is_extended_id=False)]
    t0 = time.time()
    for m in sent:
        dev.send(m)
    got = [cli.recv(1.0) for _ in sent]
    for a, b in zip(sent, got):
        assert b is not None and b.equals(a, timestamp_delta=None, check_channel=False, check_direction=False)
        assert t0 - 1 <= b.timestamp <= time.time()
    cli.send(can.Message(arbitration_id=0x64, data=b"\x0b", is_extended_id=False))  # and back
    back = dev.recv(1.0)
    assert back is not None and back.arbitration_id == 0x64 and bytes(back.data) == b"\x0b"
    assert cli.recv(0.05) is None  # nothing more: a timeout, not an error


def test_a_reader_that_is_late_loses_nothing(link):
    """20,000 frames (10 s of a 1 kHz RFT stream) written while nobody reads: far more than a UNIX
    socket's kernel budget holds (a few hundred writes), so the sender's own buffer must keep them;
    the late reader then gets every one, in order."""
    dev, cli = link
    n = 20_000
    for i in range(n):
        dev.send(can.Message(arbitration_id=0x1B, data=i.to_bytes(4, "little"), is_extended_id=False))
    assert dev.overruns == 0
    seen = []
    deadline = time.monotonic() + 30
    while len(seen) < n and time.monotonic() < deadline:
        m = cli.recv(0.5)
        if m is not None:
            seen.append(int.from_bytes(m.data, "little"))
    assert seen == list(range(n))


def test_the_other_end_closing_is_an_error_for_the_client(link):
    dev, cli = link
    dev.shutdown()
    with pytest.raises(can.CanOperationError, match="closed"):
        cli.recv(1.0)
    assert not os.path.exists(dev._path)  # the device side removed its socket


def test_nobody_listening_is_an_initialisation_error(tmp_path):
    with pytest.raises(can.CanInitializationError, match="nobody listens"):
        PipeBus(str(tmp_path / "none.sock"), connect_timeout_s=0.1)


def test_a_peer_closed_by_the_sending_thread_during_a_receive_is_a_lost_link_not_an_error(link):
    """The device side's sending thread drops a client whose socket failed (mock_hw.canpipe._flush)
    while the command thread waits in recv on that same socket: the wait ends as a link that went
    away (the device listens for the next client), not as an EBADF traceback. Seen once when Ctrl-C
    reached a whole probe session's process group (tests/system/test_probe_cli.py)."""
    import threading

    dev, cli = link
    cli.send(can.Message(arbitration_id=0x64, data=b"\x0b", is_extended_id=False))
    assert dev.recv(1.0) is not None  # the device has its client
    errors: list[BaseException] = []

    def wait() -> None:
        try:
            dev.recv(1.0)
        except BaseException as e:  # noqa: BLE001 - the test reports whatever escaped
            errors.append(e)

    t = threading.Thread(target=wait)
    t.start()
    time.sleep(0.2)  # the receiver is in its select() on the client's socket
    with dev._lock:  # what _flush does when a send to the client fails
        peer, dev._peer = dev._peer, None
    peer.close()
    t.join(3.0)
    assert not t.is_alive() and errors == []
