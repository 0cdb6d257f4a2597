"""``polishcell check-sensor``: stream from an ATI Net F/T for a while and report its health.

``polishcell check-sensor --netft HOST[:PORT] [--seconds N] [--counts-per-force C]
[--counts-per-torque C] [--fetch-calibration] [--expected-rate HZ] [--stale-after S]`` prints
one JSON object on stdout:

- ``host``, ``port``, ``seconds`` (as run), ``counts_per_force``, ``counts_per_torque`` (counts
  per N and per N·m, as used), ``calibration`` (where they came from: default, options or
  the box's ``netftapi2.xml``) and ``expected_rate_hz`` (``null``: not checked);
- ``samples``, ``rate_hz`` (samples per second over the run), ``gaps`` (samples missing),
  ``duplicates``, ``out_of_order``, ``status_errors``, ``malformed`` (datagrams);
- ``wrench_mean``, ``wrench_std``: six numbers each, N and N·m (``null`` with no samples);
- ``faults``: the reasons, in the order they latched; ``ok``: no fault and at least one sample.

It exits 0 only when ``ok``, else 1. An unreachable box is a fault in the report, not a crash.
Bad options exit 2 with one line on stderr. ``--fetch-calibration`` reads the scale from
``http://HOST/netftapi2.xml`` (and the RDT rate, unless ``--expected-rate`` is given); it
cannot be combined with the counts options. With an expected rate, a measured rate below
80 % of it is a fault.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import urllib.error
import urllib.request
from dataclasses import replace
from typing import Any

from app.cli.errors import UsageError
from drivers.base import DriverError, FloatArray, SensorHealth
from drivers.netft import (
    RDT_PORT,
    NetFtCalibration,
    NetFtConfig,
    NetFtSensor,
    parse_netftapi2_xml,
)

MAX_SECONDS = 3600.0
DEFAULT_SECONDS = 5.0
#: Short: the command is a quick check, and a box that takes longer to answer is suspect.
FETCH_TIMEOUT_S = 2.0
#: A measured rate below this share of the expected one is a fault.
RATE_TOLERANCE = 0.8
#: How often the loop calls ``check`` (the worker does it every control cycle).
_POLL_S = 0.01
_XML_READ_LIMIT = 1 << 20
_DEFAULTS = NetFtConfig(host="-")


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "check-sensor",
        help="stream from an ATI Net F/T and print a JSON health report",
        description=(
            "Stream RDT records from an ATI Net F/T for --seconds and print one JSON object: "
            "samples, rate_hz, gaps, duplicates, out_of_order, status_errors, malformed, "
            "wrench_mean and wrench_std (N, N·m), faults and ok. Exits 0 only when ok."
        ),
    )
    p.add_argument(
        "--netft",
        required=True,
        metavar="HOST[:PORT]",
        help=f"the box (port {RDT_PORT} unless given; [v6-address]:PORT for IPv6)",
    )
    p.add_argument(
        "--seconds",
        type=float,
        default=DEFAULT_SECONDS,
        metavar="N",
        help=f"how long to stream (default {DEFAULT_SECONDS:g}, at most {MAX_SECONDS:g})",
    )
    p.add_argument("--counts-per-force", type=float, metavar="C", help="counts per N")
    p.add_argument("--counts-per-torque", type=float, metavar="C", help="counts per N·m")
    p.add_argument(
        "--fetch-calibration",
        action="store_true",
        help="read counts per force/torque (and the RDT rate) from http://HOST/netftapi2.xml",
    )
    p.add_argument(
        "--expected-rate",
        type=float,
        metavar="HZ",
        help="the box's RDT rate; a measured rate below 80%% of it is a fault",
    )
    p.add_argument(
        "--stale-after",
        type=float,
        metavar="S",
        help=f"no sample for this long is a fault (default {_DEFAULTS.stale_after_s:g} s, "
        "as in the driver)",
    )
    p.set_defaults(func=run)


def parse_netft_address(text: str) -> tuple[str, int]:
    """``HOST``, ``HOST:PORT`` or ``[V6]:PORT`` → (host, port).

    Raises
    ------
    UsageError
        No host, or a port that is not a whole number 1–65535.
    """
    value = text.strip()
    port_text: str | None = None
    if value.startswith("["):
        end = value.find("]")
        if end < 0 or (end + 1 < len(value) and value[end + 1] != ":"):
            raise UsageError(f"--netft: {text!r} is not HOST[:PORT] ([v6-address]:PORT)")
        host = value[1:end]
        if end + 1 < len(value):
            port_text = value[end + 2 :]
    elif value.count(":") == 1:
        host, port_text = value.split(":")
    else:
        # More than one colon without brackets is a bare IPv6 address.
        host = value
    if not host or any(c.isspace() for c in host):
        raise UsageError(f"--netft: {text!r} has no host")
    if port_text is None:
        return host, RDT_PORT
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise UsageError(f"--netft: port must be a whole number 1–65535, got {port_text!r}")
    return host, int(port_text)


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def fetch_calibration(http_host: str, timeout_s: float = FETCH_TIMEOUT_S) -> NetFtCalibration:
    """Read ``http://HTTP_HOST/netftapi2.xml`` and parse it (``HTTP_HOST`` may carry a port).

    Raises
    ------
    OSError
        The box's web server did not answer (``urllib.error.URLError`` is one).
    ValueError
        It answered with something that is not a usable calibration.
    """
    url = f"http://{http_host}/netftapi2.xml"
    with urllib.request.urlopen(url, timeout=timeout_s) as response:
        data = response.read(_XML_READ_LIMIT + 1)
    return parse_netftapi2_xml(data)


def _check_number(option: str, value: float | None, upper: float | None = None) -> None:
    if value is None:
        return
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"{option}: must be a positive finite number, got {value:g}")
    if upper is not None and value > upper:
        raise UsageError(f"{option}: must be at most {upper:g}, got {value:g}")


def _numbers(values: Any) -> list[float] | None:
    if values is None:
        return None
    out = [float(v) for v in values]
    # JSON has no NaN; a statistic that is not finite is as good as none.
    return out if all(math.isfinite(v) for v in out) else None


def _report(
    config: NetFtConfig,
    elapsed_s: float,
    health: SensorHealth | None,
    malformed: int,
    stats: tuple[FloatArray, FloatArray] | None,
    faults: list[str],
) -> dict[str, Any]:
    h = health or SensorHealth()
    faults = faults + h.faults
    rate = h.samples / elapsed_s if elapsed_s > 0 else 0.0
    expected = config.expected_rate_hz
    if expected is not None and h.samples and rate < RATE_TOLERANCE * expected:
        faults.append(
            f"rate {rate:.1f} Hz is below {RATE_TOLERANCE:.0%} of the expected {expected:g} Hz"
        )
    if h.samples == 0 and not faults:
        # A run shorter than the first-sample timeout must still say why it is not ok.
        faults.append(f"no samples in {elapsed_s:.3f} s")
    return {
        "host": config.host,
        "port": config.port,
        "seconds": round(elapsed_s, 3),
        "samples": h.samples,
        "rate_hz": round(rate, 1),
        "gaps": h.gaps,
        "duplicates": h.duplicates,
        "out_of_order": h.out_of_order,
        "status_errors": h.status_errors,
        "malformed": malformed,
        "wrench_mean": _numbers(stats[0]) if stats else None,
        "wrench_std": _numbers(stats[1]) if stats else None,
        "faults": faults,
        "ok": not faults and h.samples > 0,
    }


def run_check(config: NetFtConfig, seconds: float) -> dict[str, Any]:
    """Stream for ``seconds`` and return the report (without the calibration fields).

    Stops early when nothing has arrived and a fault has latched: there is nothing more to
    learn from a box that does not answer.
    """
    faults: list[str] = []
    elapsed = 0.0
    health: SensorHealth | None = None
    malformed = 0
    stats = None
    sensor = NetFtSensor(config)
    try:
        sensor.connect()
        sensor.start()
        t0 = time.monotonic()
        deadline = t0 + seconds
        while (now := time.monotonic()) < deadline:
            if sensor.check(now) and sensor.latest() is None:
                break
            time.sleep(min(_POLL_S, deadline - now))
        sensor.check()
        elapsed = time.monotonic() - t0
        sensor.stop()
        health = sensor.health()
        malformed = sensor.malformed
        stats = sensor.wrench_stats()
    except DriverError as exc:
        faults.append(str(exc))
    finally:
        sensor.close()
    return _report(config, elapsed, health, malformed, stats, faults)


def run(args: argparse.Namespace) -> int:
    host, port = parse_netft_address(args.netft)
    _check_number("--seconds", args.seconds, MAX_SECONDS)
    _check_number("--counts-per-force", args.counts_per_force)
    _check_number("--counts-per-torque", args.counts_per_torque)
    _check_number("--expected-rate", args.expected_rate)
    _check_number("--stale-after", args.stale_after, MAX_SECONDS)
    explicit = args.counts_per_force is not None or args.counts_per_torque is not None
    if args.fetch_calibration and explicit:
        raise UsageError(
            "--fetch-calibration: cannot be combined with --counts-per-force/--counts-per-torque"
        )
    config = NetFtConfig(host=host, port=port, expected_rate_hz=args.expected_rate)
    if args.stale_after is not None:
        config = replace(config, stale_after_s=args.stale_after)
    source = "default"
    faults: list[str] = []
    if explicit:
        source = "options"
        config = replace(
            config,
            counts_per_force=args.counts_per_force or config.counts_per_force,
            counts_per_torque=args.counts_per_torque or config.counts_per_torque,
        )
    elif args.fetch_calibration:
        source = "netftapi2.xml"
        try:
            calibration = fetch_calibration(_url_host(host))
        except (OSError, ValueError) as exc:
            reason = exc.reason if isinstance(exc, urllib.error.URLError) else exc
            faults.append(
                f"calibration: cannot read http://{_url_host(host)}/netftapi2.xml: {reason}"
            )
        else:
            config = replace(
                config,
                counts_per_force=calibration.counts_per_force,
                counts_per_torque=calibration.counts_per_torque,
                expected_rate_hz=(
                    args.expected_rate
                    if args.expected_rate is not None
                    else calibration.rdt_rate_hz
                ),
            )
    errors = config.validate()
    if errors:
        raise UsageError("; ".join(errors))
    if faults:
        # Without the box's scale the readings would be in the wrong units: do not stream.
        report = _report(config, 0.0, None, 0, None, faults)
    else:
        report = run_check(config, args.seconds)
    report["calibration"] = source
    report["counts_per_force"] = config.counts_per_force
    report["counts_per_torque"] = config.counts_per_torque
    report["expected_rate_hz"] = config.expected_rate_hz
    print(json.dumps(report))
    sys.stdout.flush()
    return 0 if report["ok"] else 1
