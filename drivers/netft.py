"""ATI Net F/T over RDT (Raw Data Transfer): a :class:`~drivers.base.ForceSensor` on UDP.

Protocol (ATI's Net F/T and Ethernet Axia manuals, "UDP Interface Using RDT")
-----------------------------------------------------------------------------
The box listens on UDP port 49152 and answers the address and port a request came from. A
request is 8 bytes, network byte order, ``>HHI``: the header ``0x1234``, the command, and a
sample count (0: stream until told to stop). Commands used here: ``0x0002`` start real-time
streaming (one record per datagram), ``0x0000`` stop, ``0x0042`` set the software bias (the
box zeroes itself at its current load). A record is 36 bytes, ``>III6i``: ``rdt_sequence``
(one per record sent, uint32, wraps), ``ft_sequence`` (the box's internal sample counter),
``status`` (0 is healthy; anything else, the high bit included, is an error), then Fx, Fy, Fz,
Tx, Ty, Tz in counts. Force = counts / counts-per-force, torque = counts / counts-per-torque;
both come from the box's configuration page ``http://HOST/netftapi2.xml`` (``cfgcpf``,
``cfgcpt``, in the units ``scfgfu``/``scfgtu`` the box is set to): see
:func:`parse_netftapi2_xml`. In buffered mode one datagram carries several records; the
receiver accepts any whole number of them.

Threads
-------
A background thread receives, parses, converts to SI and publishes the newest sample by a
reference swap, so :meth:`NetFtSensor.latest` never blocks and never touches the socket. The
counters and faults sit behind a lock held for a few microseconds per datagram.

Accounting (all on ``rdt_sequence``, modulo 2**32)
--------------------------------------------------
- a record newer than the newest by ``d`` adds ``d - 1`` to ``gaps`` (samples missing);
- the same number as the newest is a duplicate (counted, dropped);
- an older one is out of order (counted, dropped: ``latest`` only moves forward); if it fills
  a gap counted before, that gap is taken back off ``gaps``;
- a datagram that is not a whole number of records is counted in ``malformed`` and dropped.

Faults latch (each kind once, in :attr:`SensorHealth.faults`, until the next ``start``): a
nonzero status word, no sample for ``stale_after_s`` while started (or none within
``first_sample_timeout_s`` of the start), more than ``max_gap_burst`` samples missing within
``gap_window_s``, and a socket error. ``latest`` keeps returning samples after a fault; the
caller checks :attr:`NetFtSensor.faulted` every cycle and calls :meth:`NetFtSensor.check`.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import threading
import time
import xml.etree.ElementTree as ET
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from core.validation import Issue
from drivers.base import Device, DriverError, FloatArray, ForceSample, SensorHealth

__all__ = [
    "CMD_BIAS",
    "CMD_START_REALTIME",
    "CMD_STOP",
    "RDT_HEADER",
    "RDT_PORT",
    "RDT_RECORD",
    "RDT_REQUEST",
    "NetFtCalibration",
    "NetFtConfig",
    "NetFtSensor",
    "RdtRecord",
    "parse_netftapi2_xml",
    "parse_rdt_datagram",
    "rdt_request",
    "sequence_diff",
]

#: The box's default RDT port.
RDT_PORT = 49152
RDT_HEADER = 0x1234
CMD_STOP = 0x0000
CMD_START_REALTIME = 0x0002
CMD_BIAS = 0x0042
#: Request: header, command, sample count (0 = until stopped).
RDT_REQUEST = struct.Struct(">HHI")
#: Record: rdt_sequence, ft_sequence, status, Fx, Fy, Fz, Tx, Ty, Tz (counts).
RDT_RECORD = struct.Struct(">III6i")

_SEQ_MOD = 1 << 32
_SEQ_HALF = 1 << 31
#: Largest UDP payload: any datagram fits, so an oversized one is seen as malformed, not cut.
_DATAGRAM_MAX = 65536
#: Missing sequence numbers remembered so a late arrival can take its gap back.
_MISSING_REMEMBERED = 1024
#: A single gap larger than this is not itemised (it faults as a burst anyway).
_MISSING_ITEMISED = 64
#: Longest the receive thread sleeps in ``recv``: bounds how late ``stop`` and stale checks are.
_RECV_TIMEOUT_MAX_S = 0.1
_JOIN_TIMEOUT_S = 1.0
_XML_MAX_BYTES = 1 << 20

#: Newtons per unit of the box's force setting (``scfgfu``), keys normalised by ``_unit_key``.
_NEWTON_PER_UNIT = {
    "n": 1.0,
    "kn": 1000.0,
    "lbf": 4.4482216152605,
    "klbf": 4448.2216152605,
    "kgf": 9.80665,
    "gf": 0.00980665,
}
#: Newton-metres per unit of the box's torque setting (``scfgtu``).
_NEWTON_METRE_PER_UNIT = {
    "nm": 1.0,
    "nmm": 0.001,
    "ncm": 0.01,
    "knm": 1000.0,
    "lbfin": 4.4482216152605 * 0.0254,
    "lbfft": 4.4482216152605 * 0.3048,
    "klbfin": 4448.2216152605 * 0.0254,
    "kgfcm": 9.80665 * 0.01,
    "kgfm": 9.80665,
    "gfcm": 0.00980665 * 0.01,
}


def _positive_error(name: str, value: object) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return Issue(name, f"must be a number (got {value!r})")
    if not (math.isfinite(value) and value > 0):
        return Issue(name, f"must be positive and finite (got {value})")
    return None


def _int_error(name: str, value: object, lo: int, hi: int | None = None) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int):
        return Issue(name, f"must be a whole number (got {value!r})")
    if value < lo or (hi is not None and value > hi):
        limit = f"≥ {lo}" if hi is None else f"{lo}–{hi}"
        return Issue(name, f"must be {limit} (got {value})")
    return None


@dataclass(frozen=True)
class NetFtConfig:
    """How to reach and judge a Net F/T box.

    Attributes
    ----------
    host : str
        Name or address of the box.
    port : int
        Its RDT port (49152 unless changed on the box's communication page).
    counts_per_force : float
        Counts per newton (``cfgcpf`` converted to N by :func:`parse_netftapi2_xml`). The
        default of 1,000,000 is common but not universal: read it from the box.
    counts_per_torque : float
        Counts per newton-metre (``cfgcpt``, likewise).
    expected_rate_hz : float or None
        The box's RDT output rate (``comrdtrate``). The driver does not fault on rate alone
        (gaps and staleness catch a slow stream); ``check-sensor`` compares the measured rate
        with it. None: not checked.
    stale_after_s : float
        No sample for this long while streaming is a fault, s.
    first_sample_timeout_s : float
        No first sample this long after ``start`` is a fault, s (the box answering at all).
    max_gap_burst : int
        More samples than this missing within ``gap_window_s`` is a fault.
    gap_window_s : float
        The window ``max_gap_burst`` counts over, s.
    recv_buffer_bytes : int
        Socket receive buffer asked for (the OS may cap it): room for the receive thread to
        fall behind briefly without the kernel dropping records.
    """

    host: str
    port: int = RDT_PORT
    counts_per_force: float = 1_000_000.0
    counts_per_torque: float = 1_000_000.0
    expected_rate_hz: float | None = None
    stale_after_s: float = 0.05
    first_sample_timeout_s: float = 0.5
    max_gap_burst: int = 10
    gap_window_s: float = 0.1
    recv_buffer_bytes: int = 262_144

    def validate(self) -> list[str]:
        """One message per bad field, each starting with the field name; empty when valid."""
        host: object = self.host
        messages: list[str] = []
        if not isinstance(host, str) or not host.strip() or any(c.isspace() for c in host):
            messages.append(
                Issue("host", f"must be a name or address without spaces (got {host!r})")
            )
        messages += [
            m
            for m in (
                _int_error("port", self.port, 1, 65535),
                _positive_error("counts_per_force", self.counts_per_force),
                _positive_error("counts_per_torque", self.counts_per_torque),
                None
                if self.expected_rate_hz is None
                else _positive_error("expected_rate_hz", self.expected_rate_hz),
                _positive_error("stale_after_s", self.stale_after_s),
                _positive_error("first_sample_timeout_s", self.first_sample_timeout_s),
                _int_error("max_gap_burst", self.max_gap_burst, 0),
                _positive_error("gap_window_s", self.gap_window_s),
                _int_error("recv_buffer_bytes", self.recv_buffer_bytes, 4096),
            )
            if m is not None
        ]
        return messages


@dataclass(frozen=True)
class NetFtCalibration:
    """The scale a box reports on ``netftapi2.xml``, converted to SI.

    Attributes
    ----------
    counts_per_force, counts_per_torque : float
        Counts per N and per N·m.
    force_unit, torque_unit : str
        The units the box is set to (``scfgfu``, ``scfgtu``) as it spells them; "" if absent.
    rdt_rate_hz : float or None
        The RDT output rate (``comrdtrate``), if reported.
    """

    counts_per_force: float
    counts_per_torque: float
    force_unit: str = ""
    torque_unit: str = ""
    rdt_rate_hz: float | None = None


def _unit_key(unit: str) -> str:
    return "".join(c for c in unit.lower() if c not in " -.·*_/")


def parse_netftapi2_xml(data: str | bytes) -> NetFtCalibration:
    """The calibration in a Net F/T's ``netftapi2.xml`` (``cfgcpf``, ``cfgcpt``, units).

    ``cfgcpf``/``cfgcpt`` are counts per the box's configured unit; they are converted to
    counts per N and N·m with ``scfgfu``/``scfgtu`` (N, kN, lbf, klbf, kgf, gf; N-m, N-mm,
    N-cm, kN-m, lbf-in, lbf-ft, klbf-in, kgf-cm, kgf-m, gf-cm). A missing unit is taken as SI.

    Raises
    ------
    ValueError
        Not XML, a count missing or not a positive number, or a unit not known.
    """
    if len(data) > _XML_MAX_BYTES:
        raise ValueError(Issue("netftapi2.xml", f"larger than {_XML_MAX_BYTES} bytes"))
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise ValueError(Issue("netftapi2.xml", f"not XML ({exc})")) from None
    # Local names, whatever namespace a firmware puts the elements in.
    fields: dict[str, str] = {}
    for element in root.iter():
        tag = element.tag.rsplit("}", 1)[-1].lower() if isinstance(element.tag, str) else ""
        if tag and tag not in fields:
            fields[tag] = (element.text or "").strip()

    def counts(name: str) -> float:
        text = fields.get(name)
        if text is None:
            raise ValueError(Issue("netftapi2.xml", f"no <{name}>"))
        try:
            value = float(text)
        except ValueError:
            raise ValueError(
                Issue("netftapi2.xml", f"<{name}> is not a number ({text!r})")
            ) from None
        if not (math.isfinite(value) and value > 0):
            raise ValueError(Issue("netftapi2.xml", f"<{name}> must be positive (got {text!r})"))
        return value

    def si_per_unit(name: str, table: dict[str, float], default: str) -> tuple[str, float]:
        unit = fields.get(name, "")
        factor = table.get(_unit_key(unit or default))
        if factor is None:
            raise ValueError(Issue("netftapi2.xml", f"<{name}> unit {unit!r} is not known"))
        return unit, factor

    force_unit, n_per_unit = si_per_unit("scfgfu", _NEWTON_PER_UNIT, "N")
    torque_unit, nm_per_unit = si_per_unit("scfgtu", _NEWTON_METRE_PER_UNIT, "N-m")
    rate: float | None = None
    rate_text = fields.get("comrdtrate")
    if rate_text:
        try:
            rate = float(rate_text)
        except ValueError:
            rate = None
        if rate is not None and not (math.isfinite(rate) and rate > 0):
            rate = None
    # counts/unit ÷ (SI/unit) = counts per SI unit.
    return NetFtCalibration(
        counts_per_force=counts("cfgcpf") / n_per_unit,
        counts_per_torque=counts("cfgcpt") / nm_per_unit,
        force_unit=force_unit,
        torque_unit=torque_unit,
        rdt_rate_hz=rate,
    )


def rdt_request(command: int, sample_count: int = 0) -> bytes:
    """The 8-byte RDT request for ``command`` (0 samples: until stopped)."""
    return RDT_REQUEST.pack(RDT_HEADER, command, sample_count)


class RdtRecord(NamedTuple):
    """One RDT record as sent: sequences, status, and the six readings in counts."""

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]


def parse_rdt_datagram(data: bytes | bytearray | memoryview) -> list[RdtRecord] | None:
    """The records in one datagram, or None if it is not a whole, nonzero number of them."""
    size = RDT_RECORD.size
    if len(data) == 0 or len(data) % size:
        return None
    out = []
    for offset in range(0, len(data), size):
        rdt, ft, status, fx, fy, fz, tx, ty, tz = RDT_RECORD.unpack_from(data, offset)
        out.append(RdtRecord(rdt, ft, status, (fx, fy, fz, tx, ty, tz)))
    return out


def sequence_diff(new: int, old: int) -> int:
    """``new - old`` on the uint32 circle, in ``[-2**31, 2**31)``: positive when newer."""
    return (new - old + _SEQ_HALF) % _SEQ_MOD - _SEQ_HALF


class NetFtSensor(Device):
    """An ATI Net F/T streaming over RDT; see the module docstring for the rules.

    ``clock`` is the time base of :attr:`ForceSample.t_s` and of the stale checks
    (``time.monotonic`` unless a test passes another).

    Raises
    ------
    ValueError
        From the constructor, if ``config.validate()`` finds anything.
    """

    def __init__(self, config: NetFtConfig, clock: Callable[[], float] = time.monotonic) -> None:
        errors = config.validate()
        if errors:
            raise ValueError("; ".join(errors))
        self.config = config
        self._clock = clock
        self._scale = np.array(
            [config.counts_per_force] * 3 + [config.counts_per_torque] * 3, dtype=np.float64
        )
        self._recv_timeout_s = min(
            max(min(config.stale_after_s, config.first_sample_timeout_s) / 2.0, 0.001),
            _RECV_TIMEOUT_MAX_S,
        )
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._lock = threading.Lock()
        self._started = False
        self._reset_locked(0.0)

    # Everything below ``_reset_locked`` is guarded by ``_lock`` except ``_latest``, which is
    # only ever replaced whole (a reference swap is atomic), so ``latest`` needs no lock.
    def _reset_locked(self, now: float) -> None:
        self._latest: ForceSample | None = None
        self._start_t = now
        self._last_t: float | None = None
        self._newest_seq: int | None = None
        self._missing: OrderedDict[int, None] = OrderedDict()
        self._gap_events: deque[tuple[float, int]] = deque()
        self._gap_window_sum = 0
        self._samples = 0
        self._gaps = 0
        self._duplicates = 0
        self._out_of_order = 0
        self._status_errors = 0
        self._malformed = 0
        self._faults: list[str] = []
        self._fault_kinds: set[str] = set()
        self._stat_n = 0
        self._stat_mean = np.zeros(6)
        self._stat_m2 = np.zeros(6)

    # -- lifecycle --------------------------------------------------------------------------

    def connect(self) -> None:
        """Open the UDP socket towards the box. Sends nothing (RDT has no handshake).

        Raises
        ------
        DriverError
            The host does not resolve or has no route.
        """
        if self._sock is not None:
            return
        cfg = self.config
        try:
            infos = socket.getaddrinfo(cfg.host, cfg.port, type=socket.SOCK_DGRAM)
        except (socket.gaierror, UnicodeError) as exc:
            raise DriverError(f"Net F/T {cfg.host}:{cfg.port}: cannot resolve ({exc})") from None
        family, kind, proto, _, address = infos[0]
        sock = socket.socket(family, kind, proto)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cfg.recv_buffer_bytes)
            sock.settimeout(self._recv_timeout_s)
            # A connected UDP socket takes datagrams from the box only, and reports an ICMP
            # "port unreachable" as ConnectionRefusedError instead of silence.
            sock.connect(address)
        except OSError as exc:
            sock.close()
            raise DriverError(f"Net F/T {cfg.host}:{cfg.port}: {exc.strerror or exc}") from None
        self._sock = sock

    def close(self) -> None:
        """Stop streaming and close the socket. Idempotent; safe after a failed connect."""
        self.stop()
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def start(self) -> None:
        """Reset the counters and faults and ask the box to stream (command 0x0002).

        Raises
        ------
        DriverError
            Not connected, or the request could not be sent.
        """
        sock = self._require_socket()
        if self._started:
            return
        self._drain(sock)
        with self._lock:
            self._reset_locked(self._clock())
            self._started = True
        self._stop_event = threading.Event()
        self._thread = threading.Thread(
            target=self._receive_loop,
            args=(sock, self._stop_event),
            name=f"netft-rdt-{self.config.host}",
            daemon=True,
        )
        self._thread.start()
        try:
            sock.send(rdt_request(CMD_START_REALTIME))
        except OSError as exc:
            self.stop()
            raise DriverError(self._where(f"cannot send start: {exc.strerror or exc}")) from None

    def stop(self) -> None:
        """Ask the box to stop (command 0x0000) and join the receive thread. Idempotent."""
        with self._lock:
            was_started, self._started = self._started, False
        if was_started and self._sock is not None:
            # Stopping a box that cannot be reached leaves nothing to undo.
            with contextlib.suppress(OSError):
                self._sock.send(rdt_request(CMD_STOP))
        self._stop_event.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(_JOIN_TIMEOUT_S)

    def bias(self) -> None:
        """Zero the box at its current load (command 0x0042); later samples read ~0.

        Raises
        ------
        DriverError
            Not connected, or the request could not be sent.
        """
        sock = self._require_socket()
        try:
            sock.send(rdt_request(CMD_BIAS))
        except OSError as exc:
            raise DriverError(self._where(f"cannot send bias: {exc.strerror or exc}")) from None

    # -- state ------------------------------------------------------------------------------

    def latest(self) -> ForceSample | None:
        """The newest sample (N, N·m, bias removed by the box), or None before the first."""
        return self._latest

    def health(self) -> SensorHealth:
        """A copy of the counters since :meth:`start`; ``gaps`` counts missing samples."""
        with self._lock:
            return SensorHealth(
                samples=self._samples,
                gaps=self._gaps,
                duplicates=self._duplicates,
                out_of_order=self._out_of_order,
                status_errors=self._status_errors,
                faults=list(self._faults),
            )

    @property
    def faulted(self) -> bool:
        """A fault has latched since :meth:`start`."""
        return bool(self._faults)

    @property
    def fault_reason(self) -> str | None:
        """The first fault since :meth:`start`, or None."""
        faults = self._faults
        return faults[0] if faults else None

    @property
    def malformed(self) -> int:
        """Datagrams since :meth:`start` that were not a whole number of records."""
        return self._malformed

    @property
    def started(self) -> bool:
        return self._started

    def wrench_stats(self) -> tuple[FloatArray, FloatArray] | None:
        """Mean and standard deviation of the accepted samples since :meth:`start` (N, N·m),
        or None before the first."""
        with self._lock:
            if self._stat_n == 0:
                return None
            std = np.sqrt(self._stat_m2 / self._stat_n)
            return self._stat_mean.copy(), std

    def check(self, now: float | None = None) -> bool:
        """Latch a stale fault if the stream has gone quiet; True if faulted.

        The worker calls it every cycle (``now`` from the same clock as the samples); the
        receive thread calls it too whenever ``recv`` times out, so a quiet stream faults
        even between the worker's checks.
        """
        t = self._clock() if now is None else now
        with self._lock:
            if self._started:
                cfg = self.config
                if self._last_t is None:
                    if t - self._start_t > cfg.first_sample_timeout_s:
                        self._fault_locked(
                            "stale",
                            f"stale: no sample within {cfg.first_sample_timeout_s:g} s of start "
                            f"(is RDT enabled on {cfg.host}:{cfg.port}?)",
                        )
                elif t - self._last_t > cfg.stale_after_s:
                    self._fault_locked(
                        "stale",
                        f"stale: no sample for {t - self._last_t:.3f} s "
                        f"(limit {cfg.stale_after_s:g} s)",
                    )
            return bool(self._faults)

    # -- receive thread ---------------------------------------------------------------------

    def _receive_loop(self, sock: socket.socket, stop: threading.Event) -> None:
        buffer = bytearray(_DATAGRAM_MAX)
        view = memoryview(buffer)
        while not stop.is_set():
            try:
                n = sock.recv_into(buffer)
            except TimeoutError:
                self.check()
                continue
            except ConnectionRefusedError:
                self._fault("refused", self._where("connection refused (nothing listens there)"))
                self.check()
                continue
            except OSError as exc:
                if stop.is_set():
                    break
                self._fault("socket", self._where(f"receive error: {exc.strerror or exc}"))
                # A persistent socket error must not spin the thread.
                stop.wait(self._recv_timeout_s)
                continue
            now = self._clock()
            records = parse_rdt_datagram(view[:n])
            with self._lock:
                if not self._started:
                    continue
                if records is None:
                    self._malformed += 1
                else:
                    for record in records:
                        self._accept_locked(record, now)
            # Malformed datagrams alone must not hide a stream that has stopped.
            self.check(now)

    def _accept_locked(self, record: RdtRecord, now: float) -> None:
        wrench = np.array(record.counts, dtype=np.float64) / self._scale
        if not np.isfinite(wrench).all():
            self._malformed += 1
            return
        # Shared with the control thread: nobody may change a published reading in place.
        wrench.flags.writeable = False
        seq = record.rdt_sequence
        if self._newest_seq is not None:
            d = sequence_diff(seq, self._newest_seq)
            if d == 0:
                self._duplicates += 1
                return
            if d < 0:
                self._out_of_order += 1
                if seq in self._missing:
                    del self._missing[seq]
                    self._gaps -= 1
                return
            if d > 1:
                self._record_gap_locked(seq, d - 1, now)
        self._newest_seq = seq
        self._last_t = now
        self._samples += 1
        if record.status != 0:
            self._status_errors += 1
            self._fault_locked("status", f"status error 0x{record.status:08x}")
        self._latest = ForceSample(wrench_n=wrench, sequence=seq, t_s=now, status=record.status)
        # Welford: a running mean and variance without keeping the samples.
        self._stat_n += 1
        delta = wrench - self._stat_mean
        self._stat_mean += delta / self._stat_n
        self._stat_m2 += delta * (wrench - self._stat_mean)

    def _record_gap_locked(self, seq: int, missing: int, now: float) -> None:
        cfg = self.config
        self._gaps += missing
        if missing <= _MISSING_ITEMISED:
            for k in range(missing, 0, -1):
                self._missing[(seq - k) % _SEQ_MOD] = None
            while len(self._missing) > _MISSING_REMEMBERED:
                self._missing.popitem(last=False)
        self._gap_events.append((now, missing))
        self._gap_window_sum += missing
        while self._gap_events and self._gap_events[0][0] < now - cfg.gap_window_s:
            self._gap_window_sum -= self._gap_events.popleft()[1]
        if self._gap_window_sum > cfg.max_gap_burst:
            self._fault_locked(
                "gap burst",
                f"gap burst: {self._gap_window_sum} samples missing within "
                f"{cfg.gap_window_s:g} s (limit {cfg.max_gap_burst})",
            )

    # -- helpers ----------------------------------------------------------------------------

    def _fault(self, kind: str, reason: str) -> None:
        with self._lock:
            if self._started:
                self._fault_locked(kind, reason)

    def _fault_locked(self, kind: str, reason: str) -> None:
        if kind not in self._fault_kinds:
            self._fault_kinds.add(kind)
            self._faults.append(reason)

    def _require_socket(self) -> socket.socket:
        if self._sock is None:
            raise DriverError(self._where("not connected"))
        return self._sock

    def _where(self, message: str) -> str:
        return f"Net F/T {self.config.host}:{self.config.port}: {message}"

    def _drain(self, sock: socket.socket) -> None:
        """Drop datagrams left from an earlier stream, so they are not counted in this one."""
        sock.setblocking(False)
        try:
            while True:
                sock.recv(_DATAGRAM_MAX)
        except OSError:
            pass  # Empty (BlockingIOError) or an old ICMP error: either way, nothing left.
        finally:
            # Non-blocking mode cleared the timeout the receive loop relies on.
            sock.settimeout(self._recv_timeout_s)
