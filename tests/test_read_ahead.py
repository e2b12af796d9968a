"""socc._threads.read_ahead: a producer on a second thread, items in order, its errors raised in
the consumer, and a consumer that stops stops the producer."""

import threading
import time

import pytest

from socc import _threads
from socc._threads import read_ahead


def test_items_arrive_in_order_made_on_another_thread(monkeypatch):
    monkeypatch.setattr(_threads.config, "NUMBA_NUM_THREADS", 2)
    threads = []

    def items():
        for i in range(50):
            threads.append(threading.current_thread())
            yield i

    assert list(read_ahead(items(), depth=3)) == list(range(50))
    assert threading.current_thread() not in threads


def test_a_producer_error_is_raised_in_the_consumer_after_the_items_before_it(monkeypatch):
    monkeypatch.setattr(_threads.config, "NUMBA_NUM_THREADS", 2)

    def items():
        yield 1
        yield 2
        raise ValueError("pulse 3 is bad")

    got = []
    with pytest.raises(ValueError, match="pulse 3 is bad"):
        for item in read_ahead(items()):
            got.append(item)
    assert got == [1, 2]


def test_stopping_the_consumer_stops_and_closes_the_producer(monkeypatch):
    monkeypatch.setattr(_threads.config, "NUMBA_NUM_THREADS", 2)
    made, closed = [], []

    def items():
        try:
            for i in range(10_000):
                made.append(i)
                yield i
        finally:
            closed.append(threading.current_thread())

    stream = read_ahead(items(), depth=2)
    assert next(stream) == 0
    time.sleep(0.05)
    stream.close()
    assert len(made) <= 4  # the one taken, two buffered, one waiting to be put
    assert closed and closed[0] is not threading.current_thread()
    assert not any(t.name == "socc-read-ahead" for t in threading.enumerate())


def test_one_core_is_plain_iteration(monkeypatch):
    monkeypatch.setattr(_threads.config, "NUMBA_NUM_THREADS", 1)
    where = []

    def items():
        where.append(threading.current_thread())
        yield "only"

    assert list(read_ahead(items())) == ["only"]
    assert where == [threading.current_thread()]
