"""overlapped(): results in the jobs' order, one boot at a time, runs overlapping, a failure cancelling the rest.

No sleeps: each job's phases wait on events the others set, with generous deadlines; a wait that
times out is the failure (what would happen if the jobs ran one after another).
"""

from __future__ import annotations

import threading

import pytest
from piezo_experiments.overlap import overlapped

DEADLINE_S = 30.0


def test_results_come_in_order_boots_one_at_a_time_and_runs_overlap():
    booted = {k: threading.Event() for k in range(4)}
    log, lock, in_boot = [], threading.Lock(), []
    busy = set()

    def work(job, session, gate, cancel):
        with lock:
            assert session not in busy, "a session shared by two jobs at once"
            busy.add(session)
        try:
            with gate.booting() as started:
                with lock:
                    in_boot.append(job)
                    assert len(in_boot) == 1, f"two boots at once: {in_boot}"
                    log.append(("boot", job))
                in_boot.remove(job)
                started()
                booted[job].set()
            # The run: job k streams until job k + 1 has booted, so run k and boot k + 1 overlap
            # (one after another, this wait would time out).
            if job + 1 in booted:
                assert booted[job + 1].wait(DEADLINE_S), f"job {job + 1} did not boot while job {job} ran"
            return job * 10, session
        finally:
            with lock:
                busy.discard(session)

    results = list(overlapped(range(4), ["A", "B"], work))
    assert [r for r, _ in results] == [0, 10, 20, 30]
    assert {s for _, s in results} == {"A", "B"}
    assert [j for _, j in log] == [0, 1, 2, 3]


def test_a_failed_job_cancels_the_running_one_and_no_later_job_starts():
    started_jobs, stopped_by_cancel = [], []
    second_running = threading.Event()

    def work(job, session, gate, cancel):
        started_jobs.append(job)
        with gate.booting() as started:
            started()
        if job == 0:
            assert second_running.wait(DEADLINE_S)
            raise RuntimeError("job 0 failed")
        if job == 1:
            second_running.set()
            assert cancel.wait(DEADLINE_S), "job 1 was never cancelled"
            stopped_by_cancel.append(job)
            return job
        return job

    with pytest.raises(RuntimeError, match="job 0 failed"):
        list(overlapped(range(5), ["A", "B"], work))
    assert stopped_by_cancel == [1]
    assert sorted(started_jobs) == [0, 1]      # the failure cancelled at once: no later job started


def test_a_later_job_failing_first_is_the_error_reported_not_the_earlier_ones_cancellation():
    def work(job, session, gate, cancel):
        if job == 0:
            assert cancel.wait(DEADLINE_S), "job 0 was never cancelled"
            raise RuntimeError("job 0 cancelled")
        raise ValueError("job 1 failed")

    with pytest.raises(ValueError, match="job 1 failed"):
        list(overlapped(range(3), ["A", "B"], work))


def test_a_consumer_that_stops_early_cancels_what_runs():
    cancelled = threading.Event()
    first_done = threading.Event()

    def work(job, session, gate, cancel):
        if job == 0:
            first_done.set()
            return job
        assert first_done.wait(DEADLINE_S)
        if cancel.wait(DEADLINE_S):
            cancelled.set()
        return job

    results = overlapped(range(3), ["A", "B"], work)
    assert next(results) == 0
    results.close()
    assert cancelled.is_set()


def test_one_session_runs_the_jobs_one_after_another():
    order = []

    def work(job, session, gate, cancel):
        with gate.booting() as started:
            order.append(("start", job))
            started()
        order.append(("end", job))
        return job

    assert list(overlapped(range(3), ["only"], work)) == [0, 1, 2]
    assert order == [("start", 0), ("end", 0), ("start", 1), ("end", 1), ("start", 2), ("end", 2)]
