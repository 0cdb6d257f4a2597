"""A job's per-tick telemetry: a never-blocking hand-off from the loop to a writer thread that
commits chunks of about 0.2 s to the database, a reader, and the job's metrics from it.

Storage: one :class:`app.models.TelemetryChunk` row per chunk, the ticks as a little-endian
float64 matrix (``n × len(columns)``, row-major, ``ndarray.tobytes()``) with the column names
beside it. Why this format: the loop's numbers go back out bit for bit (a float32 time would
lose the tick at an hour); ``numpy.frombuffer`` reads a chunk without parsing (JSON is two to
three times the size and parsed number by number); and the column list travels with each
chunk, so a chunk written before a column was added still reads. 33 columns at 500 Hz are
132 kB/s: a ten-minute job is 80 MB, on a disk sized for meshes.

Hand-off: a ``collections.deque`` appended by the loop and popped by the writer. Both are
single atomic operations under the GIL, so the loop never waits for a lock the writer holds;
the bound is checked before each append (only the loop appends, so the length can only shrink
meanwhile) and a full queue drops the row and counts it. A crash loses at most the rows not
yet committed: every chunk is its own committed row (several chunks share a transaction only
when the writer has fallen behind).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt
from sqlalchemy import Engine, insert, select

from app.models import TelemetryChunk
from app.worker.loop import normal_priority
from core.metrics import METRIC_NAMES, PHASES, Telemetry, all_metrics

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "PHASE_CODES",
    "TELEMETRY_COLUMNS",
    "TelemetryChannel",
    "TelemetryReport",
    "TelemetrySink",
    "TelemetryWriter",
    "db_telemetry_sink",
    "job_metrics",
    "metrics_from_telemetry",
    "phase_names",
    "read_telemetry",
]

#: One row per control tick (SI units, base frame; the wrench in the sensor frame).
#: ``force_desired_n`` is the desired wrench (along the tool axis, nothing else);
#: ``cmd_*`` is NaN on a tick that sent nothing; ``offset_m`` and ``stiffness_n_per_m`` are
#: the controller's state (its offset along the tool axis, its stiffness estimate or NaN).
TELEMETRY_COLUMNS: tuple[str, ...] = (
    "t_s",
    "phase",
    "index",
    "force_desired_n",
    "force_measured_n",
    "fx_n",
    "fy_n",
    "fz_n",
    "tx_n_m",
    "ty_n_m",
    "tz_n_m",
    "cmd_x_m",
    "cmd_y_m",
    "cmd_z_m",
    "cmd_rx_rad",
    "cmd_ry_rad",
    "cmd_rz_rad",
    "act_x_m",
    "act_y_m",
    "act_z_m",
    "act_rx_rad",
    "act_ry_rad",
    "act_rz_rad",
    "plan_x_m",
    "plan_y_m",
    "plan_z_m",
    "axis_x",
    "axis_y",
    "axis_z",
    "v_plan_m_per_s",
    "offset_m",
    "stiffness_n_per_m",
    "loop_period_s",
)

#: The ``phase`` column's codes: the job phases of :data:`core.metrics.PHASES`, then the two
#: final ones (the tick on which the job ended).
PHASE_CODES: dict[str, int] = {name: k for k, name in enumerate((*PHASES, "done", "failed"))}
_PHASE_NAMES = tuple(PHASE_CODES)

DTYPE = "<f8"


def phase_names(codes: npt.ArrayLike) -> list[str]:
    """The phase names of a ``phase`` column."""
    return [_PHASE_NAMES[int(c)] for c in np.asarray(codes).tolist()]


class TelemetryChannel(Protocol):
    """Where the loop puts one job's rows. :meth:`put` and :meth:`finish` never block."""

    @property
    def accepted(self) -> int: ...

    @property
    def dropped(self) -> int: ...

    @property
    def done(self) -> bool: ...

    def put(self, row: Sequence[float]) -> bool: ...

    def finish(self) -> None: ...

    def close(self, timeout_s: float | None = None) -> TelemetryReport: ...


#: ``job_id -> channel``: the worker opens one channel per job.
TelemetrySink = Callable[[int], TelemetryChannel]


@dataclass(frozen=True)
class TelemetryReport:
    """What a writer did: rows and chunks committed, rows dropped at the queue or lost to a
    failing database, and the database errors it saw."""

    job_id: int
    rows: int
    chunks: int
    dropped: int
    lost: int = 0
    errors: tuple[str, ...] = field(default_factory=tuple)


class TelemetryWriter:
    """One job's telemetry: rows in from the loop, chunks out to the database.

    Parameters
    ----------
    engine : Engine
        A migrated database (the ``telemetry_chunks`` table).
    job_id : int
    columns : tuple of str
        The names of a row's values, in order.
    chunk_s : float
        A chunk is committed once its rows span this much of their own time (``t_s``, the
        first column), s.
    max_queue : int
        Rows waiting for the writer before :meth:`put` drops (8 s at 500 Hz by default).
    poll_s : float
        How often the writer looks for rows, s.
    max_attempts : int
        Commits of a chunk tried before its rows are given up as lost.
    """

    def __init__(
        self,
        engine: Engine,
        job_id: int,
        *,
        columns: tuple[str, ...] = TELEMETRY_COLUMNS,
        chunk_s: float = 0.2,
        max_queue: int = 4096,
        poll_s: float = 0.02,
        max_attempts: int = 3,
    ) -> None:
        if not (math.isfinite(chunk_s) and chunk_s > 0):
            raise ValueError(f"chunk_s: must be positive (got {chunk_s})")
        if max_queue < 1:
            raise ValueError(f"max_queue: must be ≥ 1 (got {max_queue})")
        self.engine = engine
        self.job_id = job_id
        self.columns = columns
        self._columns_text = ",".join(columns)
        self.chunk_s = float(chunk_s)
        self.max_queue = int(max_queue)
        self._poll_s = poll_s
        self._max_attempts = max_attempts
        self._queue: deque[Sequence[float]] = deque()
        self._accepted = 0
        self._dropped = 0
        self._finishing = False
        self._finish = threading.Event()
        self._done = threading.Event()
        self.rows_written = 0
        self.chunks_written = 0
        self.lost = 0
        self.errors: list[str] = []
        self._thread = threading.Thread(
            target=self._run, name=f"telemetry-job-{job_id}", daemon=True
        )
        self._thread.start()

    # -- the loop's side: never blocks ---------------------------------------------------------

    @property
    def accepted(self) -> int:
        return self._accepted

    @property
    def dropped(self) -> int:
        return self._dropped

    @property
    def done(self) -> bool:
        """The writer has committed everything it will (after :meth:`finish`)."""
        return self._done.is_set()

    def put(self, row: Sequence[float]) -> bool:
        """Queue one row; False (and counted in :attr:`dropped`) when full or finished."""
        if self._finishing or len(self._queue) >= self.max_queue:
            self._dropped += 1
            return False
        self._queue.append(row)
        self._accepted += 1
        return True

    def finish(self) -> None:
        """No more rows: the writer commits what it has and stops. Returns at once."""
        self._finishing = True
        self._finish.set()

    # -- anyone else's side ---------------------------------------------------------------------

    def close(self, timeout_s: float | None = 10.0) -> TelemetryReport:
        """:meth:`finish`, wait for the writer (at most ``timeout_s``), and report."""
        self.finish()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self.errors.append(f"writer still busy after {timeout_s} s")
        return self.report()

    def report(self) -> TelemetryReport:
        return TelemetryReport(
            job_id=self.job_id,
            rows=self.rows_written,
            chunks=self.chunks_written,
            dropped=self._dropped,
            lost=self.lost,
            errors=tuple(self.errors),
        )

    # -- the writer thread ------------------------------------------------------------------------

    def _run(self) -> None:
        normal_priority()
        pending: list[Sequence[float]] = []
        ready: list[tuple[int, list[Sequence[float]], int]] = []  # (seq, rows, attempts)
        seq = 0
        try:
            while True:
                # Read before draining: every row put before finish() is in the deque by now.
                finishing = self._finish.is_set()
                queue = self._queue
                while queue:
                    pending.append(queue.popleft())
                for rows in self._split(pending, final=finishing):
                    ready.append((seq, rows, 0))
                    seq += 1
                if ready:
                    ready = self._commit(ready)
                if finishing and not queue and not pending and not ready:
                    return
                if not (finishing and ready):
                    self._finish.wait(self._poll_s)
        except Exception as e:  # the thread must end with a report, never silently
            self.errors.append(f"writer crashed: {type(e).__name__}: {e}")
        finally:
            self._done.set()

    def _split(self, pending: list[Sequence[float]], final: bool) -> list[list[Sequence[float]]]:
        """Take the complete chunks off the front of ``pending`` (all of it when final)."""
        chunks: list[list[Sequence[float]]] = []
        start = 0
        while start < len(pending):
            t_end = float(pending[start][0]) + self.chunk_s
            stop = start
            while stop < len(pending) and float(pending[stop][0]) < t_end - 1e-12:
                stop += 1
            if stop == len(pending) and not final:
                break
            chunks.append(pending[start:stop])
            start = stop
        del pending[:start]
        return chunks

    def _commit(
        self, ready: list[tuple[int, list[Sequence[float]], int]]
    ) -> list[tuple[int, list[Sequence[float]], int]]:
        """Commit the chunks in one transaction; returns those to try again."""
        values = []
        n_rows = 0
        for seq, rows, _ in ready:
            data = np.asarray(rows, dtype=np.float64)
            n_rows += data.shape[0]
            values.append(
                {
                    "job_id": self.job_id,
                    "seq": seq,
                    "t0_s": float(data[0, 0]),
                    "t1_s": float(data[-1, 0]),
                    "n": int(data.shape[0]),
                    "columns": self._columns_text,
                    "data": data.astype(DTYPE, copy=False).tobytes(),
                }
            )
        try:
            with self.engine.begin() as conn:
                conn.execute(insert(TelemetryChunk), values)
        except Exception as e:
            self.errors.append(f"{type(e).__name__}: {e}"[:500])
            retry = []
            for seq, rows, attempts in ready:
                if attempts + 1 >= self._max_attempts:
                    self.lost += len(rows)
                else:
                    retry.append((seq, rows, attempts + 1))
            return retry
        self.chunks_written += len(values)
        self.rows_written += n_rows
        return []


def db_telemetry_sink(
    engine: Engine, *, chunk_s: float = 0.2, max_queue: int = 4096
) -> TelemetrySink:
    """A :data:`TelemetrySink` that opens a :class:`TelemetryWriter` on ``engine`` per job."""

    def open_channel(job_id: int) -> TelemetryChannel:
        return TelemetryWriter(engine, job_id, chunk_s=chunk_s, max_queue=max_queue)

    return open_channel


# --- reading --------------------------------------------------------------------------------


def read_telemetry(engine: Engine, job_id: int) -> dict[str, FloatArray]:
    """A job's committed telemetry, one array per column, ticks in order.

    Chunks are read in ``seq`` order; a job without telemetry gives empty arrays of the
    standard columns.
    """
    with engine.connect() as conn:
        chunks = conn.execute(
            select(TelemetryChunk.n, TelemetryChunk.columns, TelemetryChunk.data)
            .where(TelemetryChunk.job_id == job_id)
            .order_by(TelemetryChunk.seq)
        ).all()
    if not chunks:
        return {name: np.empty(0) for name in TELEMETRY_COLUMNS}
    parts: dict[str, list[FloatArray]] = {}
    for n, columns_text, data in chunks:
        names = columns_text.split(",")
        matrix = np.frombuffer(data, dtype=DTYPE).reshape(n, len(names))
        for i, name in enumerate(names):
            parts.setdefault(name, []).append(matrix[:, i])
    return {name: np.concatenate(arrays).astype(np.float64) for name, arrays in parts.items()}


def metrics_from_telemetry(
    cols: dict[str, FloatArray],
    *,
    contact_threshold_n: float = 0.5,
    nominal_period_s: float | None = None,
) -> dict[str, float]:
    """:func:`core.metrics.all_metrics` of a job's telemetry columns.

    The measured force stands for the force (the real cell knows no other). The final tick
    (``done``/``failed``) counts as retract, as in the offline simulator; ticks with a
    non-finite reading or pose (a fault's last tick) are left out.
    """
    t = cols.get("t_s", np.empty(0))
    if t.size == 0:
        out = dict.fromkeys(METRIC_NAMES, math.nan)
        out["samples"] = 0.0
        return out
    p_plan = np.column_stack([cols["plan_x_m"], cols["plan_y_m"], cols["plan_z_m"]])
    p_act = np.column_stack([cols["act_x_m"], cols["act_y_m"], cols["act_z_m"]])
    axis = np.column_stack([cols["axis_x"], cols["axis_y"], cols["axis_z"]])
    used = [t, cols["force_desired_n"], cols["force_measured_n"], cols["v_plan_m_per_s"]]
    ok = np.isfinite(np.column_stack([*used, p_plan, p_act, axis])).all(axis=1)
    code = np.minimum(cols["phase"], PHASE_CODES["retract"]).astype(np.int64)
    periods = cols["loop_period_s"]
    periods = periods[np.isfinite(periods) & (periods > 0)]
    tel = Telemetry(
        t_s=t[ok],
        phase=np.asarray(PHASES)[code[ok]],
        force_desired_n=cols["force_desired_n"][ok],
        force_n=cols["force_measured_n"][ok],
        p_plan_m=p_plan[ok],
        p_act_m=p_act[ok],
        tool_axis=axis[ok],
        v_plan_m_per_s=np.maximum(cols["v_plan_m_per_s"][ok], 0.0),
        loop_period_s=periods if periods.size else None,
        nominal_period_s=nominal_period_s,
    )
    return all_metrics(tel, contact_threshold_n=contact_threshold_n)


def job_metrics(
    engine: Engine,
    job_id: int,
    *,
    contact_threshold_n: float = 0.5,
    nominal_period_s: float | None = None,
) -> dict[str, float]:
    """The metrics of a finished job from its stored telemetry (for the job's ``metrics``;
    :func:`core.metrics.metrics_to_jsonable` turns them into JSON)."""
    return metrics_from_telemetry(
        read_telemetry(engine, job_id),
        contact_threshold_n=contact_threshold_n,
        nominal_period_s=nominal_period_s,
    )
