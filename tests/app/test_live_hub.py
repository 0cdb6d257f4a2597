"""The live hub between the worker's pump thread and the websocket clients."""

from __future__ import annotations

import asyncio
import threading

from app.live import LiveHub


def test_a_client_gets_the_events_in_order_and_only_the_newest_snapshot() -> None:
    hub = LiveHub(log_size=4)
    hub.publish({"type": "phase", "phase": "approach"})
    for k in range(5):
        hub.publish({"type": "snapshot", "k": k})
    hub.publish({"type": "phase", "phase": "contact"})
    seq, messages, missed = hub.since(0)
    assert seq == 7 and missed == 0
    assert [m.get("phase", m.get("k")) for m in messages] == ["approach", "contact", 4]
    assert hub.since(seq) == (seq, [], 0)


def test_a_client_that_fell_behind_the_log_is_told_how_much_it_missed() -> None:
    hub = LiveHub(log_size=3)
    for k in range(10):
        hub.publish({"type": "fault", "k": k})
    _seq, messages, missed = hub.since(2)
    assert [m["k"] for m in messages] == [7, 8, 9]
    assert missed == 5  # events 3..7 (seq) were dropped from the log


def test_wait_wakes_on_a_publish_from_another_thread_and_times_out_otherwise() -> None:
    hub = LiveHub()

    async def scenario() -> tuple[float, list[dict[str, object]], list[dict[str, object]]]:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        _s, none, _m = await hub.wait(0, 0.05)
        timer = threading.Timer(0.05, hub.publish, args=({"type": "mode", "mode": "jog"},))
        timer.start()
        _s, got, _m = await hub.wait(0, 5.0)
        return loop.time() - t0, none, got

    elapsed, none, got = asyncio.run(scenario())
    assert none == [] and got == [{"type": "mode", "mode": "jog"}]
    assert elapsed < 2.0  # woken by the publish, not by the 5 s timeout
