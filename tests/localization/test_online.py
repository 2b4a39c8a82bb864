"""The online loop's parts: the one-frame mailbox (latest frame wins, or blocks), the
fix rules and the accuracy it claims."""

from __future__ import annotations

import threading
import time

import pytest

from localization.online import (
    ACCURACY_FLOOR_M,
    NO_FIX_ACCURACY_M,
    Mailbox,
    horizontal_accuracy_m,
)


def test_a_mailbox_keeps_only_the_latest_item_and_counts_the_rest() -> None:
    stop = threading.Event()
    box: Mailbox[int] = Mailbox(blocking=False)
    dropped = sum(box.put(i, stop) for i in range(5))
    assert dropped == 4
    assert box.take(stop) == 4
    box.close()
    assert box.take(stop) is None


def test_a_closed_mailbox_still_hands_over_its_last_item() -> None:
    stop = threading.Event()
    box: Mailbox[str] = Mailbox(blocking=False)
    box.put("last", stop)
    box.close()
    assert box.take(stop) == "last"
    assert box.take(stop) is None


def test_a_blocking_mailbox_loses_nothing() -> None:
    stop = threading.Event()
    box: Mailbox[int] = Mailbox(blocking=True)
    drops: list[bool] = []

    def produce() -> None:
        for i in range(50):
            drops.append(box.put(i, stop))
        box.close()

    producer = threading.Thread(target=produce)
    producer.start()
    taken = []
    while (item := box.take(stop)) is not None:
        taken.append(item)
        time.sleep(0.001)
    producer.join()
    assert taken == list(range(50)) and not any(drops)


def test_stop_wakes_a_waiting_taker() -> None:
    stop = threading.Event()
    box: Mailbox[int] = Mailbox(blocking=True)
    threading.Timer(0.1, stop.set).start()
    started = time.monotonic()
    assert box.take(stop) is None
    assert time.monotonic() - started < 2


@pytest.mark.parametrize(
    ("spread_m", "accuracy_m"),
    [(0.1, ACCURACY_FLOOR_M), (4.0, 10.0), (float("nan"), NO_FIX_ACCURACY_M)],
)
def test_the_accuracy_grows_with_the_spread(spread_m: float, accuracy_m: float) -> None:
    assert horizontal_accuracy_m(spread_m) == pytest.approx(accuracy_m)
