"""FT 300 driver against the mock FT 300 on a pseudo-terminal (real time, pyserial)."""
import threading
import time

import pytest

from drivers.errors import ConnectionLost, DeviceNotFound, DeviceTimeout, WrongDevice
from drivers.ft300_serial import FT300Sensor
from drivers.spec import open_ft
from mock_hw.ft300 import MockFT300

from ft_helpers import inject, wait_until

# exactly representable with dividers 100 (N) and 1000 (Nm)
WRENCH = (1.0, -2.0, 10.5, 0.1, -0.2, 0.05)


def settle(mock, ft):
    mock.silence(None)
    time.sleep(0.1)
    sent = mock.samples_sent
    wait_until(lambda: ft.health().samples >= sent - 10, 1.0)
    time.sleep(0.05)
    return sent


@pytest.fixture
def rig():
    # starts in Modbus mode so that samples_sent counts only what the driver asked for
    mock = MockFT300(lambda: WRENCH, rate_hz=500.0, stream_on_start=False).start()
    ft = FT300Sensor(mock.path, stale_after_s=0.020)
    yield mock, ft
    ft.stop()
    mock.stop()


def test_identify_and_stream(rig):
    mock, ft = rig
    ft.start()
    s = ft.wait_for_sample(timeout_s=1.0)
    assert s.force_n == WRENCH[:3] and s.torque_nm == WRENCH[3:]
    assert ft.info.kind == "ft300-serial" and ft.info.firmware == "FTS-3.0.2"
    assert ft.info.serial == "ROB-1234" and ft.info.extra["production_year"] == "2019"
    assert mock.requests == [(3, 500), (3, 510), (3, 514), (16, 410)]
    ft.stop()
    assert wait_until(lambda: not mock.streaming), "stop did not send the 0xFF stop signal"


def test_sensor_streaming_at_power_up_is_stopped_first():
    with MockFT300(lambda: WRENCH, stream_on_start=True) as mock, FT300Sensor(mock.path) as ft:
        assert ft.wait_for_sample().force_n == WRENCH[:3]
        assert mock.stream_stops >= 1 and (3, 500) in mock.requests


def test_stream_counts_match_and_no_loss(rig):
    mock, ft = rig
    ft.start()
    ft.wait_for_sample()
    time.sleep(0.5)
    sent = settle(mock, ft)
    h = ft.health()
    assert h.samples == sent and (h.crc_errors, h.framing_errors, h.resyncs) == (0, 0, 0)


def test_corrupt_and_missing_bytes_resync_and_are_counted(rig):
    mock, ft = rig
    ft.start()
    ft.wait_for_sample()
    inject(mock, "corrupt", 1)
    time.sleep(0.05)
    inject(mock, "drop_bytes", 3)
    time.sleep(0.05)
    inject(mock, "garbage", 20)
    time.sleep(0.05)
    sent = settle(mock, ft)
    h = ft.health()
    assert h.crc_errors + h.framing_errors >= 3 and h.resyncs == 3
    # the corrupt and the shortened frame are lost; garbage costs nothing; all else arrived
    assert h.samples == sent - 2
    assert ft.latest().force_n == WRENCH[:3]


def test_silence_sets_stale_and_notifies(rig):
    mock, ft = rig
    flags = []
    went_stale = threading.Event()
    ft.add_stale_callback(lambda st: (flags.append(st), st and went_stale.set()))
    ft.start()
    ft.wait_for_sample()
    mock.silence(0.15)
    assert went_stale.wait(1.0) and ft.is_stale
    assert wait_until(lambda: flags[-1] is False, 2.0)
    assert not ft.is_stale and ft.health().stale_events == 1


def test_disconnect_is_connection_lost_and_reconnect_policy(rig):
    mock, ft = rig
    stale = threading.Event()
    ft.add_stale_callback(lambda st: st and stale.set())
    ft.start()
    s = ft.wait_for_sample()
    mock.faults.disconnect()
    assert wait_until(lambda: ft.error is not None, 2.0)
    assert isinstance(ft.error, ConnectionLost) and mock.path in str(ft.error)
    # the reader marks the stream stale right after it publishes the error: another thread may look
    # in between (it did once with both cores busy), so wait for it
    assert stale.wait(1.0)
    with pytest.raises(ConnectionLost):
        ft.wait_for_sample(after_seq=s.seq, timeout_s=0.5)
    # policy: no automatic reconnect; stop() + start() reopens, which fails clearly while the port is gone
    ft.stop()
    with pytest.raises(DeviceNotFound, match="cannot open serial port"):
        ft.start()


def test_restart_after_stop(rig):
    mock, ft = rig
    ft.start()
    ft.wait_for_sample()
    ft.stop()
    ft.start()
    assert ft.error is None
    assert ft.wait_for_sample(after_seq=ft.latest().seq).force_n == WRENCH[:3]


def test_software_tare(rig):
    mock, ft = rig
    ft.start()
    ft.wait_for_sample()
    bias = ft.tare(n_samples=20)  # the FT 300 has no device bias command: software only
    assert bias == pytest.approx(WRENCH, abs=1e-12)
    assert ft.latest_compensated().wrench() == pytest.approx((0,) * 6, abs=1e-12)


def test_wrong_firmware_is_wrong_device():
    with MockFT300(lambda: WRENCH, firmware=("XYZ", 1, 0, 0)) as mock:
        with pytest.raises(WrongDevice, match="not a Robotiq FT sensor"):
            FT300Sensor(mock.path).start()


def test_silent_port_is_timeout():
    with MockFT300(lambda: WRENCH, slave_id=7) as mock:  # answers nobody at id 9
        with pytest.raises(DeviceTimeout, match="no reply to 'read firmware version'"):
            FT300Sensor(mock.path, command_timeout_s=0.2).start()


def test_missing_port_is_device_not_found():
    with pytest.raises(DeviceNotFound, match="/dev/does-not-exist"):
        FT300Sensor("/dev/does-not-exist").start()


def test_open_ft_serial_spec():
    with MockFT300(lambda: WRENCH) as mock:
        with open_ft(f"serial:{mock.path}@19200") as ft:
            assert ft.wait_for_sample().torque_nm == WRENCH[3:]
            assert ft.info.address == f"serial:{mock.path}@19200"
