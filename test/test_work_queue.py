"""work_queue without ROS: the newest item of each kind replaces an untaken one, kinds are taken in order,
and a worker survives a failing item and stops when its queue closes."""

from __future__ import annotations

import threading

from ca_i2p_core.localization.work_queue import Rate, Worker, WorkQueue, stop_workers


def test_an_untaken_item_is_replaced_and_kinds_come_in_their_order():
    queue = WorkQueue(("initial_pose", "frame"))
    assert not queue.put("frame", 1)
    assert queue.put("frame", 2)  # replaced: the caller counts frame 1 as dropped
    assert not queue.put("initial_pose", "pose")
    assert queue.take(0) == ("initial_pose", "pose")  # first of the kinds, though it came later
    assert queue.take(0) == ("frame", 2)
    assert queue.take(0) is None


def test_clear_says_which_kinds_had_a_pending_item():
    queue = WorkQueue(("initial_pose", "frame"))
    queue.put("initial_pose", "pose")
    assert queue.clear("frame") == set()
    queue.put("frame", 1)
    assert queue.clear("initial_pose") == {"initial_pose"}
    queue.put("initial_pose", "pose")
    assert queue.clear() == {"initial_pose", "frame"} and queue.take(0) is None


def test_take_wakes_up_for_a_put_and_close_ends_the_wait():
    queue = WorkQueue(("frame",))
    threading.Timer(0.05, queue.put, ("frame", 7)).start()
    assert queue.take(timeout=10) == ("frame", 7)
    threading.Timer(0.05, queue.close).start()
    assert queue.take(timeout=10) is None and queue.closed


def test_a_worker_reports_a_failing_item_and_goes_on_until_closed():
    queue, done, errors = WorkQueue(("frame",)), [], []
    finished = threading.Event()

    def handle(item):
        if item == "bad":
            raise KeyError(item)
        done.append(item)
        finished.set()

    worker = Worker("test_worker", queue, {"frame": handle}, lambda kind, err: errors.append((kind, repr(err))))
    worker.start()
    queue.put("frame", "bad")
    while not errors:
        threading.Event().wait(0.01)
    queue.put("frame", "good")
    assert finished.wait(10)
    stop_workers([worker], timeout_s=10)
    assert not worker.is_alive() and worker.name == "test_worker" and worker.daemon
    assert errors == [("frame", "KeyError('bad')")] and done == ["good"]


def test_rate_counts_events_in_its_window():
    now = [0.0]
    rate = Rate(window_s=2.0, clock=lambda: now[0])
    for t in (0.0, 0.5, 1.0, 1.5):
        now[0] = t
        rate.tick()
    assert rate.hz() == 2.0
    now[0] = 2.7  # the first two are older than the window
    assert rate.hz() == 1.0
