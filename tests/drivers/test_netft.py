"""The ATI Net F/T RDT driver against a loopback emulator, and ``polishcell check-sensor``.

Timing bounds are generous on purpose: the emulator and the receive thread are Python threads
on a shared (often overloaded) machine, where a 50–100 ms stall of either happens. So the
streams run with a relaxed ``stale_after_s`` unless staleness is what a test measures, and tests
that end a stream on purpose (``silence_after``) set a long one so the silence they cause is
not what they measure.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import threading
import time
import urllib.error
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np
import pytest

from app.cli import check_sensor as check_sensor_command
from app.cli.errors import UsageError
from drivers.base import DriverError, ForceSensor
from drivers.netft import (
    CMD_BIAS,
    CMD_START_REALTIME,
    CMD_STOP,
    RDT_RECORD,
    NetFtCalibration,
    NetFtConfig,
    NetFtSensor,
    parse_netftapi2_xml,
    parse_rdt_datagram,
    rdt_request,
    sequence_diff,
)
from tests.fakes.rdt_emulator import EmulatorFaults, RdtEmulator

CPF = 1_000_000.0  # counts per N
CPT = 2_000.0  # counts per N·m: deliberately not CPF, so a swapped scale shows
WRENCH = np.array([1.5, -2.0, 12.5, 0.25, 0.0, -0.1])
LOAD = (
    round(WRENCH[0] * CPF),
    round(WRENCH[1] * CPF),
    round(WRENCH[2] * CPF),
    round(WRENCH[3] * CPT),
    round(WRENCH[4] * CPT),
    round(WRENCH[5] * CPT),
)
#: Default for the tests: a scheduler stall of the emulator must not read as a dead box.
RELAXED: dict[str, Any] = {"stale_after_s": 0.5, "first_sample_timeout_s": 2.0}
#: For streams a test ends on purpose: the silence must not fault within the test.
QUIET_OK: dict[str, Any] = {"stale_after_s": 5.0, "first_sample_timeout_s": 5.0}


def wait_until(predicate: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return predicate()


@contextmanager
def streaming(
    faults: EmulatorFaults | None = None,
    rate_hz: float = 1000.0,
    first_sequence: int = 1,
    load: tuple[int, int, int, int, int, int] = LOAD,
    **config: Any,
) -> Iterator[tuple[RdtEmulator, NetFtSensor]]:
    with RdtEmulator(rate_hz, first_sequence, load, faults) as emu:
        cfg = NetFtConfig(
            host=emu.host,
            port=emu.port,
            counts_per_force=CPF,
            counts_per_torque=CPT,
            **(RELAXED | config),
        )
        with NetFtSensor(cfg) as sensor:
            sensor.start()
            yield emu, sensor


def samples(sensor: NetFtSensor) -> int:
    return sensor.health().samples


# -- protocol pieces ----------------------------------------------------------------------


def test_requests_are_ati_8_byte_big_endian() -> None:
    assert rdt_request(CMD_START_REALTIME) == bytes.fromhex("1234 0002 00000000")
    assert rdt_request(CMD_STOP) == bytes.fromhex("1234 0000 00000000")
    assert rdt_request(CMD_BIAS) == bytes.fromhex("1234 0042 00000000")
    assert rdt_request(CMD_START_REALTIME, 10) == bytes.fromhex("1234 0002 0000000a")


def test_records_parse_whole_multiples_of_36_bytes_only() -> None:
    one = RDT_RECORD.pack(7, 28, 0, 1, -2, 3, -4, 5, -6)
    assert len(one) == 36
    (rec,) = parse_rdt_datagram(one) or []
    assert (rec.rdt_sequence, rec.ft_sequence, rec.status) == (7, 28, 0)
    assert rec.counts == (1, -2, 3, -4, 5, -6)
    two = one + RDT_RECORD.pack(8, 32, 0x80000000, 0, 0, 0, 0, 0, 0)
    parsed = parse_rdt_datagram(two)
    assert parsed is not None and [r.rdt_sequence for r in parsed] == [7, 8]
    assert parsed[1].status == 0x80000000
    for bad in (b"", one[:35], one + b"\0"):
        assert parse_rdt_datagram(bad) is None


def test_sequence_difference_wraps_at_2_to_the_32() -> None:
    assert sequence_diff(0, 2**32 - 1) == 1
    assert sequence_diff(5, 2**32 - 3) == 8
    assert sequence_diff(2**32 - 1, 0) == -1
    assert sequence_diff(10, 10) == 0
    assert sequence_diff(100, 90) == 10


NETFTAPI2 = """<?xml version="1.0" encoding="utf-8"?>
<netft>
  <prodname>Net F/T</prodname>
  <cfgcpf>{cpf}</cfgcpf>
  <cfgcpt>{cpt}</cfgcpt>
  <scfgfu>{fu}</scfgfu>
  <scfgtu>{tu}</scfgtu>
  <comrdtrate>1000</comrdtrate>
</netft>"""


def test_netftapi2_xml_gives_counts_per_newton_and_newton_metre() -> None:
    cal = parse_netftapi2_xml(NETFTAPI2.format(cpf=1000000, cpt=1000000, fu="N", tu="N-m"))
    assert cal == NetFtCalibration(1e6, 1e6, "N", "N-m", 1000.0)
    # Bytes as urllib returns them, and the other SI spellings a box uses.
    cal = parse_netftapi2_xml(NETFTAPI2.format(cpf=1000, cpt=10, fu="N", tu="Nmm").encode())
    assert cal.counts_per_force == 1000.0
    assert cal.counts_per_torque == pytest.approx(10_000.0)  # 10 per N·mm = 10,000 per N·m


def test_netftapi2_xml_in_imperial_units_is_converted_to_si() -> None:
    cal = parse_netftapi2_xml(NETFTAPI2.format(cpf=1000000, cpt=1000000, fu="lbf", tu="lbf-in"))
    # 1 lbf = 4.448 N: a million counts per lbf is fewer counts per N.
    assert cal.counts_per_force == pytest.approx(1e6 / 4.4482216152605)
    assert cal.counts_per_torque == pytest.approx(1e6 / 0.112984829027617)


@pytest.mark.parametrize(
    ("xml", "message"),
    [
        ("<netft><cfgcpt>1</cfgcpt></netft>", "no <cfgcpf>"),
        ("<netft><cfgcpf>x</cfgcpf><cfgcpt>1</cfgcpt></netft>", "not a number"),
        ("<netft><cfgcpf>0</cfgcpf><cfgcpt>1</cfgcpt></netft>", "must be positive"),
        (NETFTAPI2.format(cpf=1, cpt=1, fu="furlong", tu="N-m"), "not known"),
        ("<netft><cfgcpf>1", "not XML"),
    ],
)
def test_netftapi2_xml_that_is_not_usable_is_refused(xml: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_netftapi2_xml(xml)


def test_config_validation_names_each_bad_field() -> None:
    assert NetFtConfig(host="192.168.1.1").validate() == []
    errors = NetFtConfig(
        host="", port=0, counts_per_force=0.0, stale_after_s=-1.0, max_gap_burst=-1
    ).validate()
    fields = [e.split(":")[0] for e in errors]
    assert fields == ["host", "port", "counts_per_force", "stale_after_s", "max_gap_burst"]
    with pytest.raises(ValueError, match="port"):
        NetFtSensor(NetFtConfig(host="h", port=70000))


# -- against the emulator -------------------------------------------------------------------


def test_clean_stream_has_no_fault_and_converts_counts_to_si() -> None:
    with streaming() as (emu, sensor):
        assert isinstance(sensor, ForceSensor)
        assert emu.wait_for_command(CMD_START_REALTIME)
        assert emu.commands[0] == (CMD_START_REALTIME, 0)
        time.sleep(0.3)
        assert not sensor.check()
        h = sensor.health()
        s = sensor.latest()
    assert emu.bad_requests == 0
    assert h.faults == [] and not sensor.faulted and sensor.fault_reason is None
    assert 100 <= h.samples <= 450  # 300 expected at 1 kHz
    assert (h.gaps, h.duplicates, h.out_of_order, h.status_errors) == (0, 0, 0, 0)
    assert s is not None and s.status == 0
    np.testing.assert_allclose(s.wrench_n, WRENCH, atol=1e-6)
    assert abs(time.monotonic() - s.t_s) < 1.0
    stats = sensor.wrench_stats()
    assert stats is not None
    np.testing.assert_allclose(stats[0], WRENCH, atol=1e-6)
    np.testing.assert_allclose(stats[1], 0.0, atol=1e-6)


def test_sequence_wrap_past_2_to_the_32_is_not_a_gap() -> None:
    first = 2**32 - 50
    with streaming(first_sequence=first) as (_, sensor):
        assert wait_until(lambda: samples(sensor) > 150)
        h = sensor.health()
        s = sensor.latest()
    assert s is not None and s.sequence < first  # it did wrap
    assert (h.gaps, h.duplicates, h.out_of_order) == (0, 0, 0)
    assert h.faults == []


def test_dropped_records_are_counted_as_gaps_without_a_fault() -> None:
    faults = EmulatorFaults(drop_every=100, silence_after=350)  # drops 100, 200, 300
    with streaming(faults, **QUIET_OK) as (_, sensor):
        assert wait_until(lambda: samples(sensor) == 347)
        time.sleep(0.05)
        h = sensor.health()
    assert h.gaps == 3
    assert h.faults == []


def test_a_gap_burst_at_the_limit_is_tolerated() -> None:
    faults = EmulatorFaults(drop_burst=(50, 10), silence_after=100)
    with streaming(faults, max_gap_burst=10, **QUIET_OK) as (_, sensor):
        assert wait_until(lambda: samples(sensor) == 90)
        h = sensor.health()
    assert h.gaps == 10
    assert h.faults == []


def test_a_gap_burst_over_the_limit_faults() -> None:
    faults = EmulatorFaults(drop_burst=(50, 20), silence_after=100)
    with streaming(faults, max_gap_burst=10, **QUIET_OK) as (_, sensor):
        assert wait_until(lambda: samples(sensor) == 80)
        h = sensor.health()
        assert sensor.faulted
        reason = sensor.fault_reason
    assert h.gaps == 20
    assert reason is not None and reason.startswith("gap burst")
    assert "20 samples" in reason


def test_scattered_drops_add_up_to_a_burst_within_the_window() -> None:
    # Five single drops 2 ms apart: more than 4 missing inside a 0.1 s window.
    faults = EmulatorFaults(drop=frozenset({50, 52, 54, 56, 58}), silence_after=100)
    with streaming(faults, max_gap_burst=4, gap_window_s=0.1, **QUIET_OK) as (_, sensor):
        assert wait_until(lambda: samples(sensor) == 95)
        reason = sensor.fault_reason
    assert reason is not None and reason.startswith("gap burst")


def test_reordered_records_are_dropped_and_latest_stays_newest() -> None:
    faults = EmulatorFaults(reorder=frozenset({20, 98}), silence_after=100)
    first = 1000
    with streaming(faults, first_sequence=first, **QUIET_OK) as (_, sensor):
        assert wait_until(lambda: sensor.health().out_of_order == 2)
        time.sleep(0.05)
        h = sensor.health()
        s = sensor.latest()
    assert s is not None and s.sequence == first + 99  # 98 arrived after 99 and was dropped
    assert h.samples == 98
    assert h.gaps == 0  # the late arrivals took back the gaps they had left
    assert h.faults == []


def test_duplicates_are_counted_and_dropped() -> None:
    faults = EmulatorFaults(duplicate=frozenset({10, 20}), silence_after=50)
    with streaming(faults, **QUIET_OK) as (_, sensor):
        assert wait_until(lambda: sensor.health().duplicates == 2)
        time.sleep(0.05)
        h = sensor.health()
    assert h.samples == 50
    assert (h.gaps, h.out_of_order) == (0, 0)
    assert h.faults == []


def test_a_status_error_faults_with_its_hex_value() -> None:
    faults = EmulatorFaults(status_from=40, status_word=0x8000_4000)
    with streaming(faults) as (_, sensor):
        assert wait_until(lambda: sensor.faulted)
        h = sensor.health()
        s = sensor.latest()
    assert sensor.fault_reason == "status error 0x80004000"
    assert h.status_errors >= 1
    assert s is not None and s.status == 0x8000_4000
    assert h.samples >= 41  # latest keeps coming after the fault


def test_silence_faults_stale_within_stale_after_s() -> None:
    faults = EmulatorFaults(silence_after=100)
    with streaming(faults, stale_after_s=0.05) as (_, sensor):
        assert wait_until(lambda: samples(sensor) == 100)
        assert wait_until(lambda: sensor.faulted, timeout_s=1.0)
        seen = time.monotonic()
        s = sensor.latest()
        reason = sensor.fault_reason
    assert reason is not None and reason.startswith("stale")
    assert s is not None
    # Detected by the receive thread alone (nobody called check): 0.05 s plus a margin.
    assert seen - s.t_s < 0.05 + 0.5


def test_no_first_sample_faults_stale() -> None:
    faults = EmulatorFaults(silence_after=0)
    with streaming(faults, first_sample_timeout_s=0.1) as (_, sensor):
        assert wait_until(lambda: sensor.faulted, timeout_s=1.0)
        reason = sensor.fault_reason
        assert sensor.latest() is None
    assert reason is not None and reason.startswith("stale: no sample within 0.1 s")


def test_check_from_the_worker_latches_a_stale_fault() -> None:
    with streaming() as (_, sensor):
        assert wait_until(lambda: sensor.latest() is not None)
        s = sensor.latest()
        assert s is not None
        assert not sensor.check(s.t_s + 0.4)
        assert sensor.check(s.t_s + 0.6)
        reason = sensor.fault_reason
        time.sleep(0.05)
        # Latched: fresh samples do not clear it, and it is listed once.
        assert sensor.faulted
        assert sensor.health().faults == [reason]
    assert reason is not None and reason.startswith("stale: no sample for 0.6")


def test_bias_is_sent_and_zeroes_the_next_readings() -> None:
    with streaming() as (emu, sensor):
        assert wait_until(lambda: (s := sensor.latest()) is not None and s.wrench_n[2] > 12.0)
        sensor.bias()
        assert emu.wait_for_command(CMD_BIAS)
        assert wait_until(
            lambda: (s := sensor.latest()) is not None and np.allclose(s.wrench_n, 0.0)
        )
        # The box subtracts the load it had when biased, not whatever it sees later.
        emu.set_load((0, 0, LOAD[2] + round(CPF), 0, 0, 0))
        assert wait_until(
            lambda: (s := sensor.latest()) is not None and abs(s.wrench_n[2] - 1.0) < 1e-9
        )
        s = sensor.latest()
    assert s is not None
    np.testing.assert_allclose(s.wrench_n, [-1.5, 2.0, 1.0, -0.25, 0.0, 0.1], atol=1e-9)


def test_stop_sends_0x0000_and_joins_the_receive_thread() -> None:
    with streaming() as (emu, sensor):
        assert wait_until(lambda: sensor.latest() is not None)
        sensor.stop()
        assert emu.wait_for_command(CMD_STOP)
        assert not sensor.started
        assert not [t for t in threading.enumerate() if t.name.startswith("netft-rdt")]
        assert wait_until(lambda: not emu.streaming)
        sensor.stop()  # idempotent: no second stop request
        time.sleep(0.02)
        assert [c for c, _ in emu.commands] == [CMD_START_REALTIME, CMD_STOP]


def test_restart_resets_the_counters_and_faults() -> None:
    with streaming() as (emu, sensor):
        assert wait_until(lambda: samples(sensor) > 20)
        assert sensor.check(time.monotonic() + 1.0)
        sensor.stop()
        assert wait_until(lambda: not emu.streaming)
        sensor.start()
        assert not sensor.faulted
        assert wait_until(lambda: samples(sensor) > 20)
        sensor.stop()
        h = sensor.health()
        s = sensor.latest()
    assert h.faults == []
    # The emulator numbers each stream from 1: every sample counted is of the new stream.
    assert s is not None and h.samples == s.sequence


def test_malformed_datagrams_are_counted_not_fatal() -> None:
    with streaming(**QUIET_OK) as (emu, sensor):
        assert wait_until(lambda: sensor.latest() is not None)
        emu.send_raw(b"\x00" * 35)
        emu.send_raw(b"\x00" * 37)
        emu.send_raw(b"")
        assert wait_until(lambda: sensor.malformed == 3)
        n = samples(sensor)
        assert wait_until(lambda: samples(sensor) > n + 20)  # still receiving
        h = sensor.health()
    assert h.faults == []
    assert h.gaps == 0


def test_close_is_idempotent_and_safe_without_or_after_a_failed_connect() -> None:
    sensor = NetFtSensor(NetFtConfig(host="127.0.0.1"))
    sensor.close()
    sensor.close()
    with pytest.raises(DriverError, match="not connected"):
        sensor.start()
    with pytest.raises(DriverError, match="not connected"):
        sensor.bias()
    bad = NetFtSensor(NetFtConfig(host="no-such-host.invalid"))
    with pytest.raises(DriverError, match="cannot resolve"):
        bad.connect()
    bad.close()
    bad.close()
    with streaming() as (_, sensor):
        assert wait_until(lambda: sensor.latest() is not None)
        sensor.close()
        sensor.close()
        assert not sensor.started


def unused_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_nothing_listening_faults_instead_of_raising() -> None:
    cfg = NetFtConfig(host="127.0.0.1", port=unused_udp_port(), first_sample_timeout_s=0.2)
    with NetFtSensor(cfg) as sensor:
        sensor.start()
        assert wait_until(lambda: sensor.faulted, timeout_s=1.0)
        assert sensor.latest() is None
        faults = sensor.health().faults
    assert any("refused" in f or f.startswith("stale") for f in faults)


# -- polishcell check-sensor ----------------------------------------------------------------


def cli(argv: list[str]) -> int:
    """What ``app.cli.main`` does for this subcommand: UsageError → one line, exit 2."""
    parser = argparse.ArgumentParser(prog="polishcell")
    sub = parser.add_subparsers(dest="command", required=True)
    check_sensor_command.add_parser(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f"polishcell {args.command}: error: {exc}", file=sys.stderr)
        return 2


REPORT_KEYS = {
    "samples",
    "rate_hz",
    "gaps",
    "duplicates",
    "out_of_order",
    "status_errors",
    "malformed",
    "faults",
    "wrench_mean",
    "wrench_std",
    "ok",
    "calibration",
    "counts_per_force",
    "counts_per_torque",
}


def test_check_sensor_against_the_emulator_reports_ok(capsys: pytest.CaptureFixture[str]) -> None:
    with RdtEmulator(500.0, load_counts=LOAD) as emu:
        rc = cli(
            [
                "check-sensor",
                f"--netft={emu.host}:{emu.port}",
                "--seconds=0.3",
                f"--counts-per-force={CPF:g}",
                f"--counts-per-torque={CPT:g}",
                "--stale-after=0.5",
            ]
        )
    out, err = capsys.readouterr()
    report = json.loads(out)
    assert rc == 0, report["faults"]
    assert err == ""
    assert set(report) >= REPORT_KEYS
    assert report["ok"] is True and report["faults"] == []
    assert report["samples"] > 50  # 150 expected
    assert 250 <= report["rate_hz"] <= 700
    assert report["calibration"] == "options"
    np.testing.assert_allclose(report["wrench_mean"], WRENCH, atol=1e-6)
    np.testing.assert_allclose(report["wrench_std"], 0.0, atol=1e-6)


def test_check_sensor_faults_a_rate_below_the_expected(capsys: pytest.CaptureFixture[str]) -> None:
    with RdtEmulator(200.0, load_counts=LOAD) as emu:
        address = f"--netft={emu.host}:{emu.port}"
        rc = cli(["check-sensor", address, "--seconds=0.3", "--expected-rate=1000"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert report["ok"] is False
    assert any(f.startswith("rate ") for f in report["faults"])


def test_check_sensor_uses_the_fetched_calibration(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    asked: list[str] = []

    def fake_fetch(http_host: str, timeout_s: float = 2.0) -> NetFtCalibration:
        asked.append(http_host)
        return NetFtCalibration(1000.0, 10.0, "N", "N-m", 500.0)

    monkeypatch.setattr(check_sensor_command, "fetch_calibration", fake_fetch)
    with RdtEmulator(500.0, load_counts=(0, 0, 12_500, 0, 0, 25)) as emu:
        address = f"--netft={emu.host}:{emu.port}"
        options = ["--fetch-calibration", "--stale-after=0.5", "--expected-rate=100"]
        rc = cli(["check-sensor", address, "--seconds=0.3", *options])
    report = json.loads(capsys.readouterr().out)
    assert rc == 0, report["faults"]
    assert asked == ["127.0.0.1"]  # the web page is on the box's address, port 80
    assert report["calibration"] == "netftapi2.xml"
    assert report["counts_per_force"] == 1000.0
    assert report["expected_rate_hz"] == 100.0  # the option wins over the box's 500
    np.testing.assert_allclose(report["wrench_mean"], [0, 0, 12.5, 0, 0, 2.5], atol=1e-9)


def test_check_sensor_reports_an_unreadable_calibration(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def failing_fetch(http_host: str, timeout_s: float = 2.0) -> NetFtCalibration:
        raise urllib.error.URLError("timed out")

    monkeypatch.setattr(check_sensor_command, "fetch_calibration", failing_fetch)
    rc = cli(["check-sensor", "--netft=127.0.0.1:1", "--fetch-calibration"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert report["ok"] is False and report["samples"] == 0
    assert report["faults"] == [
        "calibration: cannot read http://127.0.0.1/netftapi2.xml: timed out"
    ]


def test_check_sensor_shorter_than_the_first_sample_timeout_still_says_why(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with RdtEmulator(500.0, faults=EmulatorFaults(silence_after=0)) as emu:
        rc = cli(["check-sensor", f"--netft={emu.host}:{emu.port}", "--seconds=0.1"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert report["faults"] and report["faults"][-1].startswith("no samples in ")


def test_fetch_calibration_reads_netftapi2_xml_over_http() -> None:
    body = NETFTAPI2.format(cpf=1000000, cpt=1000, fu="N", tu="N-mm").encode()
    paths: list[str] = []

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            paths.append(self.path)
            self.send_response(200)
            self.send_header("Content-Type", "text/xml")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: object) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        cal = check_sensor_command.fetch_calibration(f"127.0.0.1:{server.server_address[1]}")
    finally:
        server.shutdown()
        server.server_close()
    assert paths == ["/netftapi2.xml"]
    assert cal.counts_per_force == 1e6
    assert cal.counts_per_torque == pytest.approx(1e6)  # 1000 per N·mm
    assert cal.rdt_rate_hz == 1000.0


def test_check_sensor_with_nothing_listening_exits_1_with_a_fault(
    capsys: pytest.CaptureFixture[str],
) -> None:
    t0 = time.monotonic()
    rc = cli(["check-sensor", f"--netft=127.0.0.1:{unused_udp_port()}", "--seconds=0.5"])
    out, _ = capsys.readouterr()
    report = json.loads(out)
    assert rc == 1
    assert report["ok"] is False
    assert report["samples"] == 0
    assert report["faults"]
    assert report["wrench_mean"] is None
    assert time.monotonic() - t0 < 5.0


@pytest.mark.parametrize(
    ("option", "message"),
    [
        ("--netft=box:0", "--netft: port must be a whole number 1–65535, got '0'"),
        ("--netft=box:65536", "--netft: port must be a whole number 1–65535"),
        ("--netft=box:http", "--netft: port must be a whole number 1–65535"),
        ("--netft=:49152", "--netft: ':49152' has no host"),
        ("--netft=[::1", "--netft: '[::1' is not HOST[:PORT]"),
    ],
)
def test_check_sensor_bad_address_exits_2_with_one_line(
    capsys: pytest.CaptureFixture[str], option: str, message: str
) -> None:
    rc = cli(["check-sensor", option, "--seconds=0.1"])
    out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""
    assert err.count("\n") == 1
    assert message in err


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--seconds=0"], "--seconds: must be a positive finite number"),
        (["--seconds=3601"], "--seconds: must be at most 3600"),
        (["--seconds=nan"], "--seconds: must be a positive finite number"),
        (["--counts-per-force=-5"], "--counts-per-force: must be a positive"),
        (["--stale-after=0"], "--stale-after: must be a positive"),
        (["--fetch-calibration", "--counts-per-torque=1000"], "cannot be combined"),
    ],
)
def test_check_sensor_bad_options_exit_2_with_one_line(
    capsys: pytest.CaptureFixture[str], options: list[str], message: str
) -> None:
    rc = cli(["check-sensor", "--netft=127.0.0.1", *options])
    out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""
    assert err.count("\n") == 1
    assert message in err


def test_netft_address_forms() -> None:
    parse = check_sensor_command.parse_netft_address
    assert parse("192.168.1.1") == ("192.168.1.1", 49152)
    assert parse("netft.local:50000") == ("netft.local", 50000)
    assert parse("[fe80::1]:49153") == ("fe80::1", 49153)
    assert parse("fe80::1") == ("fe80::1", 49152)
