"""What a job stop or abort answers (202): the request reached the worker; the end follows."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class JobStopAccepted(BaseModel):
    """A stop or abort written to the worker; the job is still ``running`` (its end, and the
    audit row, follow: ``GET /jobs/{id}``, the ``/cell/live`` websocket's ``stop`` and
    ``job_finished`` messages)."""

    model_config = ConfigDict(
        json_schema_extra={
            "example": {
                "id": 12,
                "state": "running",
                "requested": "stop",
                "stop_seq": 41,
                "arrival_s": 18231.402117,
            }
        }
    )

    id: int = Field(description="the job's id")
    state: Literal["running"] = Field(description="the job's state when this answered")
    requested: Literal["stop", "abort"]
    stop_seq: int = Field(description="the stop's number; the worker's answer carries it")
    arrival_s: float = Field(
        description="when the request arrived, CLOCK_MONOTONIC seconds of the cell PC (the "
        "worker's answer on /cell/live is on the same clock)"
    )
