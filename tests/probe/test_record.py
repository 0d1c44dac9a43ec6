"""The probe's log record (probe.record): old records still read and replay, malformed ones are
one-line errors, and a record written now round-trips."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from feelit.cli import main as feelit
from logs import open_log
from probe.record import (METADATA_PREFIX, friction_sample_arrays, logged_probe_ids, probe_data_from_log,
                          read_probe_record)
from probe.replay.probe_results import friction_from_log

#: one probe (id 7) logged by feelit 468c2b3, before sequence ranges were recorded (record format 1)
FORMAT1 = Path(__file__).resolve().parents[1] / "fixtures" / "format1_probe.mcap"


def test_a_format_1_record_reads_and_replays_with_the_samples_it_used(tmp_path, capsys):
    with open_log(FORMAT1) as reader:
        assert logged_probe_ids(reader) == [7]
        rec = read_probe_record(reader, 7)
        assert rec.record_format == 1 and rec.wrench_seq is None and rec.arm_seq is None and rec.complete
        data = probe_data_from_log(reader, rec)
        assert len(data.wrench_ns) > 1000 and len(data.pose_ns) > 500
        f = friction_from_log(reader, 7)
        logged = next(m.msg for m in reader.messages("/probe/result"))
        # the window selects exactly the logged samples (the traces below are equal at every logged
        # stamp). The kinetic estimate over them changed on purpose (issue 19, second round: the Huber
        # M-estimate on the raw forces replaced the median of the filtered ratio, which wastes a third
        # of the data): the logged 0.4463 was the median, the estimate now differs by less than its
        # standard error (0.013 over these 29 steady samples at 500 Hz)
        assert f.mu_kinetic != logged.mu_kinetic
        assert abs(f.mu_kinetic - logged.mu_kinetic) <= f.mu_kinetic_se
        # issue 19 changed the static fit on purpose: this 12 mm drag slips at 9.9 mm; the old change-point
        # search could not place the slip later than 3 mm before the end and handed out 0.5235 from a slip
        # point 0.9 mm early. Now: NO_SLIP (2.1 mm of sliding, 3 mm needed) on top of the old TOO_FEW_SAMPLES.
        assert logged.quality_flags == 16 and int(f.flags) == 16 | 4
        assert any("breakaway at 9.9 mm leaves only 2.1 mm" in r for r in f.reasons)
        trace = friction_sample_arrays(reader)
        assert len(trace["stamp_ns"]) == np.count_nonzero(f.phase != 0) > 100  # the logged trace is the drag's
        assert np.array_equal(trace["normal_force_n"], f.fn_n[f.phase != 0])
    copy = tmp_path / "old.mcap"
    shutil.copy(FORMAT1, copy)
    before = copy.read_bytes()
    # the check reports the changed static result, and the traces equal at every logged stamp
    assert feelit(["-v", "replay", "--check", "--no-progress", str(copy)]) == 1
    out = capsys.readouterr().out
    assert "613 at common stamps: max |diff| Fn 0 N, Ft 0 N, mu 0, speed 0 m/s" in out
    assert copy.read_bytes() == before


class _Meta:
    """A stand-in reader with only metadata (read_probe_record reads nothing else)."""

    def __init__(self, d):
        self._d = d

    def metadata(self):
        return self._d


def _good():
    with open_log(FORMAT1) as reader:
        return dict(reader.metadata()[f"{METADATA_PREFIX}7"])


@pytest.mark.parametrize("key,value,message", [
    ("config_json", "true", "config_json must be a JSON object of config sections, got bool"),
    ("config_json", "{", "config_json' is not valid JSON"),
    ("target_json", "[1, 2]", "target_json must be an object with point_m"),
    ("target_json", json.dumps({"point_m": [0, 0]}), "target_json"),
    ("window_ns", "[1]", "window_ns' must be a list of two integers"),
    ("window_ns", "[1, true]", "window_ns' must be a list of two integers"),
    ("tare_windows_ns", "[]", "tare_windows_ns must be a list of one or two windows"),
    ("drag_window_ns", "nope", "drag_window_ns' is not valid JSON"),
    ("wrench_seq", "[5]", "wrench_seq' must be a list of two integers"),
])
def test_a_malformed_record_is_a_one_line_error_naming_the_field(key, value, message):
    d = _good()
    d[key] = value
    with pytest.raises(ValueError, match=message) as e:
        read_probe_record(_Meta({f"{METADATA_PREFIX}7": d}), 7)
    assert "\n" not in str(e.value) and f"{METADATA_PREFIX}7" in str(e.value)


def test_a_missing_record_and_an_unfinished_probe():
    with pytest.raises(ValueError, match="no probe record"):
        read_probe_record(_Meta({}), 3)
    d = _good()
    for k in ("window_ns", "tare_windows_ns", "drag_window_ns"):
        d.pop(k)
    rec = read_probe_record(_Meta({f"{METADATA_PREFIX}7": d}), 7)
    assert not rec.complete
    with pytest.raises(ValueError, match="did not finish its motion"):
        probe_data_from_log(_Meta({}), rec)


def test_sequence_ranges_wrap_around_the_uint32_the_log_holds():
    from probe.record import _in_seq_range

    seq = np.array([2**32 - 2, 2**32 - 1, 0, 1, 2, 5], np.int64)
    assert _in_seq_range(seq, (2**32 - 1, 2**32 + 1)).tolist() == [False, True, True, True, False, False]
    assert _in_seq_range(seq, (1, 2)).tolist() == [False, False, False, True, True, False]
