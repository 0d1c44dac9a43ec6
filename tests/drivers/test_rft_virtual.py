"""RFT driver against the mock RFT on python-can's in-process ``virtual`` bus (real time)."""
import functools
import itertools
import threading
import time
import uuid

import pytest

from drivers.errors import DeviceTimeout, ProtocolError, WrongDevice
from drivers.rft_can import CMD_SET_BIAS, CMD_SET_FILTER, CMD_SET_RATE, RFTSensor
from drivers.spec import open_ft
from drivers.types import WrenchStatus
from mock_hw.rft import virtual_rft

import ft_helpers

# the virtual bus streams at 1 kHz with no serial line in between: poll every 2 ms, not every 5
wait_until = functools.partial(ft_helpers.wait_until, poll_s=0.002)
inject = functools.partial(ft_helpers.inject, poll_s=0.002)

# exactly representable with dividers 50 (N) and 2000 (Nm): decoding must give them back exactly
WRENCH = (1.0, -2.0, 10.5, 0.1, -0.2, 0.05)


def chan() -> str:
    return f"rft-{uuid.uuid4().hex[:8]}"


def settle(mock, ft):
    """Silence the mock and wait until the driver has everything that was sent."""
    mock.silence(None)
    time.sleep(0.05)
    sent = mock.samples_sent
    wait_until(lambda: ft.health().samples + ft.health().drops >= sent, 1.0)
    return sent


@pytest.fixture
def rig():
    c = chan()
    mock = virtual_rft(c, lambda: WRENCH).start()
    ft = RFTSensor("virtual", c, stale_after_s=0.020)
    yield mock, ft
    ft.stop()
    mock.stop()


def test_identify_configure_stream(rig):
    mock, ft = rig
    ft.start()
    s = ft.wait_for_sample(timeout_s=1.0)
    assert ft.info.kind == "rft-can" and ft.info.model == "RFT80-6A01" and ft.info.serial == "MOCK0001"
    assert ft.info.firmware == "V1.0 mock"
    assert s.force_n == WRENCH[:3] and s.torque_nm == WRENCH[3:]
    assert s.status == WrenchStatus.OK
    # the driver configured what it was asked: 1000 Hz, filter off
    assert mock.device.rate_hz == 1000 and mock.device.filter == (0, 0)
    assert CMD_SET_RATE in mock.device.commands and CMD_SET_FILTER in mock.device.commands


def test_filter_setting_reaches_device():
    c = chan()
    with virtual_rft(c, lambda: WRENCH) as mock, RFTSensor("virtual", c, rate_hz=500, filter_cutoff_hz=10) as ft:
        ft.wait_for_sample()
        assert mock.device.filter == (1, 5) and mock.device.rate_hz == 500
        assert ft.nominal_rate_hz == 500


def test_overload_flags():
    c = chan()
    with virtual_rft(c, lambda: (0, 0, 400.0, 0, 12.0, 0)) as mock, RFTSensor("virtual", c) as ft:
        s = ft.wait_for_sample()
        assert s.status == WrenchStatus.OVERLOAD_FZ | WrenchStatus.OVERLOAD_TY


def test_two_second_1khz_stream_zero_loss(rig):
    mock, ft = rig
    ft.start()
    sub = ft.subscribe(maxsize=10_000)
    first = ft.wait_for_sample().seq
    sent0 = mock.samples_sent
    time.sleep(2.0)
    sent = settle(mock, ft) - sent0
    got = [s for s in sub.drain() if s.seq > first]
    # everything the mock sent after the first sample arrived, nothing lost, nothing duplicated
    assert abs(len(got) - sent) <= 1  # +-1: the sample in flight when counting started
    assert sent >= 1500, f"mock sent only {sent} samples in 2 s"  # 1 kHz minus scheduler stalls
    h = ft.health()
    assert (h.drops, h.framing_errors, h.crc_errors) == (0, 0, 0)
    seqs = [s.seq for s in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))


def test_dropped_frames_are_counted_and_resync(rig):
    mock, ft = rig
    ft.start()
    ft.wait_for_sample()
    time.sleep(0.05)
    for _ in range(3):
        inject(mock, "drop", 1)
        time.sleep(0.02)
    time.sleep(0.05)
    sent = settle(mock, ft)
    h = ft.health()
    assert mock.faults.injected["drop"] == 3
    assert h.drops == 3 and h.framing_errors == 3 and h.resyncs == 3
    # every sample not hit by a drop arrived: resync happened on the very next pair
    assert h.samples == sent - 3


def test_truncated_and_garbage_frames_are_counted(rig):
    mock, ft = rig
    ft.start()
    ft.wait_for_sample()
    inject(mock, "corrupt", 1)
    time.sleep(0.03)
    inject(mock, "garbage", 2)
    time.sleep(0.05)
    sent = settle(mock, ft)
    h = ft.health()
    assert h.framing_errors >= 3   # the truncated frame, then each garbage first-frame replaced
    assert h.samples == sent - 1   # only the truncated sample is lost
    assert ft.latest().force_n == WRENCH[:3]


def test_silence_sets_stale_and_notifies(rig):
    mock, ft = rig
    events = []
    ev = threading.Event()
    ft.add_stale_callback(lambda st: (events.append(st), ev.set()))
    ft.start()
    ft.wait_for_sample()
    assert not ft.is_stale
    mock.silence(0.2)
    assert ev.wait(1.0), "no stale notification"
    assert ft.is_stale and events[0] is True
    assert wait_until(lambda: events[-1] is False, 2.0), "stream resumed but not reported"
    assert ft.health().stale_events == 1


def test_tare_with_device_bias(rig):
    mock, ft = rig
    ft.start()
    ft.wait_for_sample()
    bias = ft.tare(n_samples=50)
    assert CMD_SET_BIAS in mock.device.commands
    # the device zeroed itself, so what is left for the software bias is (exactly) nothing
    assert bias == (0.0,) * 6
    s = ft.latest_compensated()
    assert s.force_n == (0.0, 0.0, 0.0) and s.torque_nm == (0.0, 0.0, 0.0)


def test_software_tare(rig):
    mock, ft = rig
    ft.start()
    ft.wait_for_sample()
    bias = ft.tare(n_samples=50, use_device_bias=False)
    assert CMD_SET_BIAS not in mock.device.commands
    assert bias == pytest.approx(WRENCH, abs=1e-12)
    s = ft.latest_compensated()
    assert s.wrench() == pytest.approx((0.0,) * 6, abs=1e-12)
    assert ft.latest().wrench() == WRENCH  # raw samples keep the bias


def test_tare_follows_a_changing_source():
    c = chan()
    n = itertools.count()
    src = lambda: (0.02 * (next(n) % 2), 0, 5.0, 0, 0, 0)  # alternates 0 / 0.02 N on Fx  # noqa: E731
    with virtual_rft(c, src), RFTSensor("virtual", c) as ft:
        ft.wait_for_sample()
        b = ft.tare(n_samples=100, use_device_bias=False)
        assert b[0] == pytest.approx(0.01, abs=0.0021)  # mean of 100 alternating samples (+-1 sample)
        assert b[2] == 5.0


def test_no_sensor_is_timeout():
    ft = RFTSensor("virtual", chan(), command_timeout_s=0.1)
    with pytest.raises(DeviceTimeout, match="no reply to 'read model name'"):
        ft.start()


def test_wrong_model_is_wrong_device():
    c = chan()
    with virtual_rft(c, lambda: WRENCH, model="ACME-9000"):
        with pytest.raises(WrongDevice, match="ACME-9000"):
            RFTSensor("virtual", c).start()


def test_refused_setting_is_protocol_error():
    c = chan()
    with virtual_rft(c, lambda: WRENCH) as mock:
        orig = mock.device.handle

        def refuse_filter(data):
            if data[0] == CMD_SET_FILTER:
                return mock.device._reply(bytes([CMD_SET_FILTER, 0, 3]))
            return orig(data)

        mock.device.handle = refuse_filter
        with pytest.raises(ProtocolError, match="EEPROM"):
            RFTSensor("virtual", c).start()


def test_invalid_rate_is_value_error():
    with pytest.raises(ValueError, match="output rate 750 Hz"):
        RFTSensor("virtual", "x", rate_hz=750)


def test_open_ft_virtual_and_restart():
    c = chan()
    with virtual_rft(c, lambda: WRENCH):
        ft = open_ft(f"can:virtual:{c}")
        with ft:
            assert ft.wait_for_sample().force_n == WRENCH[:3]
            n1 = ft.health().samples
        with ft:  # stop + start again: re-identifies and streams
            s = ft.wait_for_sample(after_seq=ft.latest().seq)
            assert ft.health().samples > n1 and s.force_n == WRENCH[:3]


def test_foreign_node_on_the_sensor_ids_is_wrong_device():
    """Something on ids 0x01/0x02 answers, but not with RFT replies."""
    import can

    c = chan()
    other = can.Bus(interface="virtual", channel=c, receive_own_messages=False)
    stop = threading.Event()

    def chatter():
        while not stop.is_set():
            msg = other.recv(0.01)
            if msg is not None and msg.arbitration_id == 0x64:
                for fid in (1, 2):  # a two-frame reply whose first byte never echoes the command
                    other.send(can.Message(arbitration_id=fid, data=b"\xEE" * 8, is_extended_id=False))

    t = threading.Thread(target=chatter, daemon=True)
    t.start()
    try:
        with pytest.raises(WrongDevice, match="not an RFT reply"):
            RFTSensor("virtual", c, command_timeout_s=0.2).start()
    finally:
        stop.set()
        t.join()
        other.shutdown()


def test_vanished_sensor_on_virtual_bus_goes_stale():
    """The virtual bus has no link state: a disconnected sensor is silence -> stale (the policy)."""
    c = chan()
    mock = virtual_rft(c, lambda: WRENCH).start()
    stale = threading.Event()
    try:
        with RFTSensor("virtual", c) as ft:
            ft.add_stale_callback(lambda st: st and stale.set())
            ft.wait_for_sample()
            mock.faults.disconnect()
            assert stale.wait(1.0) and ft.is_stale
            assert ft.error is None  # nothing broke on our side of the bus
    finally:
        mock.stop()


def test_samples_carry_the_interfaces_receive_stamp_not_the_late_reader_s():
    """A reader that gets to the bus late (here: 40 samples queued 1 ms apart, read at once) stamps
    each sample with its frames' receive time (python-can's msg.timestamp, moved onto the driver's
    clock), so the stamps keep the sensor's 1 ms spacing and end ~60 ms before the read; an
    implausible stamp (a clock 10 s off) falls back to the arrival time."""
    import can

    from drivers.clock import MonotonicClock
    from mock_hw.rft import RFTDevice

    class Replay(can.BusABC):
        def __init__(self, msgs):
            self._m = list(msgs)
            super().__init__(channel="replay")

        def send(self, msg, timeout=None):
            pass

        def _recv_internal(self, timeout):
            return (self._m.pop(0) if self._m else None), False

    dev = RFTDevice(lambda: WRENCH)
    t_last = time.time() - 0.060
    msgs = []
    for i in range(40):
        ts = t_last - (39 - i) * 0.001
        for fid, data in dev.ft_frames()[0]:
            msgs.append(can.Message(timestamp=ts, arbitration_id=fid, data=data, is_extended_id=False))
    ft = RFTSensor("replay", "x", bus=Replay(msgs), clock=MonotonicClock())
    ft._bus = ft._open_bus()
    t_read = time.monotonic_ns()
    raws = ft._read(0.0)
    age_ms = (time.time() - t_last) * 1e3  # how long ago the last sample was received, taken after the read
    assert len(raws) == 40
    stamps = [r.host_ns for r in raws]
    gaps_ms = [(b - a) * 1e-6 for a, b in zip(stamps, stamps[1:])]
    assert all(abs(g - 1.0) < 0.01 for g in gaps_ms), gaps_ms  # float64 wall stamps: ~us rounding
    # the last sample was received 60 ms (plus the time to build the messages) before the read
    assert 59 <= (t_read - stamps[-1]) * 1e-6 <= age_ms + 0.5
    far = [can.Message(timestamp=time.time() - 10.0, arbitration_id=fid, data=data, is_extended_id=False)
           for fid, data in dev.ft_frames()[0]]
    ft2 = RFTSensor("replay", "y", bus=Replay(far), clock=MonotonicClock())
    ft2._bus = ft2._open_bus()
    assert [r.host_ns for r in ft2._read(0.0)] == [None]
