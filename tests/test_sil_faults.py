"""Fault injection through the harness: the safe state within one control period, reported.

"Safe state" is checked on the outputs the H-bridges see: enable low and every duty zero at
the first tick after the fault (the tick it is injected before).  "Reported" is checked on
the UART bytes, decoded with the host's codec: a fault_event frame with the fault's bit, and
the bit set in every later telemetry frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hil.build import build_sil
from hil.design_file import load_design
from hil.faults import FAULT_BITS, Fault
from hil.lockstep import Lockstep, Scenario
from hil.sil_lib import SilFirmware
from hil.testing import fixture_path
from hil.wire import load_spec
from host.codec import CobsDeframer, FrameDecoder, LinkCounters

K0 = 300  # tick of the fault: 0.6 s into the run, well after start
HB_MS = 100


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("sil_faults")
    path = fixture_path(tmp / "design.json", heartbeat_timeout_ms=HB_MS)
    build = build_sil(path, tmp)
    design = dataclasses.replace(load_design(path), disturbance_amplitude=0.02)
    return design, build


def _run(built, fault: Fault, duration: float = 0.8):
    design, build = built
    fw = SilFirmware(build.library, design.n_x, design.n_u)
    try:
        runner = Lockstep(design, fw, Scenario(duration_s=duration, faults=(fault,)))
        trace = runner.run()
    finally:
        fw.close()
    return trace, runner


def _safe_at(trace, k: int) -> bool:
    return bool(trace.enable[k] == 0 and np.all(trace.duty[k] == 0))


def _reported(trace, bit_name: str, after: int) -> None:
    bit = load_spec().faults[bit_name]
    events = [(k, f) for k, f in trace.frames_named("fault_event") if f.fields["fault"] == bit]
    assert events, f"no fault_event for {bit_name}"
    assert events[0][0] >= after - 1
    tel = [f for k, f in trace.frames_named("telemetry") if k >= events[0][0]]
    assert tel and all(f.fields["fault"] & bit for f in tel)
    assert all(f.fields["flags"] & 0b100 for f in tel)  # bit2: safe state


@pytest.mark.parametrize("kind", ["out_of_range", "stuck_high"])
def test_sensor_fault_gives_the_safe_state_at_the_next_tick(built, kind: str) -> None:
    trace, _ = _run(built, Fault(kind, K0, channel=5, count=0 if kind == "out_of_range" else 1023))
    assert trace.enable[K0 - 1] == 1 and np.any(trace.duty[K0 - 1] != 0)  # was driving
    assert trace.adc[K0, 5] == (0 if kind == "out_of_range" else 1023)
    assert _safe_at(trace, K0)
    assert np.all(trace.enable[K0:] == 0)
    _reported(trace, FAULT_BITS[kind], K0)
    event = next(f for k, f in trace.frames_named("fault_event") if k >= K0)
    assert event.fields["detail"] == 5  # the sensor concerned (channel map is the identity)


def test_a_sensor_stuck_inside_the_window_is_held_but_not_a_range_fault(built) -> None:
    trace, _ = _run(built, Fault("stuck", K0, channel=2))
    held = trace.adc[K0:, 2]
    assert np.all(held == trace.adc[K0 - 1, 2])
    assert np.any(trace.adc[K0:, 3] != trace.adc[K0 - 1, 3])  # the others follow the plant
    # the firmware's range check cannot tell a frozen in-range reading from rest (see
    # hil/faults.py); it keeps driving on a wrong measurement
    assert np.all(trace.fault[K0 : K0 + 50] & load_spec().faults["sensor_range"] == 0)


def test_lost_heartbeat_gives_the_safe_state_when_the_timeout_expires(built) -> None:
    design, _ = built
    trace, runner = _run(built, Fault("heartbeat_loss", K0))
    hb_every = runner._hb_ticks
    last_hb = (K0 - 1) // hb_every * hb_every  # the last tick a heartbeat went out
    timeout_ticks = -(-HB_MS * design.control_rate_hz // 1000)
    expire = last_hb + timeout_ticks
    assert trace.enable[expire - 1] == 1
    assert _safe_at(trace, expire)
    _reported(trace, "heartbeat_lost", expire)


def test_corrupted_tables_give_the_safe_state_at_boot(built) -> None:
    trace, _ = _run(built, Fault("table_corruption", K0, byte_index=11))
    assert trace.enable[K0 - 1] == 1
    assert _safe_at(trace, K0)
    _reported(trace, "table_crc", K0)
    infos = trace.frames_named("info")
    assert len(infos) == 2  # power-on, then the reset that found the corruption
    assert infos[1][1].fields["table_crc"] != infos[0][1].fields["table_crc"]


def test_watchdog_reset_gives_the_safe_state_and_reports_the_cause(built) -> None:
    trace, _ = _run(built, Fault("watchdog", K0))
    assert trace.enable[K0 - 1] == 1
    assert _safe_at(trace, K0)
    _reported(trace, "watchdog_reset", K0)
    info = trace.frames_named("info")[-1][1]
    assert info.fields["reset_cause"] & 0x08


def test_the_host_codec_decodes_the_same_fault_reports(built) -> None:
    trace, runner = _run(built, Fault("out_of_range", K0, channel=1))
    # replay the exact UART stream through the host's deframer and decoder
    fw_bytes = b"".join(runner.uart_log)
    counters = LinkCounters()
    deframer = CobsDeframer(counters, 250)
    dec = FrameDecoder(counters=counters)
    frames = [f for raw in deframer.feed(fw_bytes) if (f := dec.decode(raw)) is not None]
    assert counters.rejected == 0
    assert [f.name for f in frames] == [f.name for _, f in trace.frames]
    ev = [f for f in frames if f.name == "fault_event"]
    assert ev and ev[0].fields["fault"] == load_spec().faults["sensor_range"]
    assert ev[0].fields["detail"] == 1
