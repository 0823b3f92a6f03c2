"""``tools.runs.pool``: jobs handed out in chunks come back each once, with its own index."""

from __future__ import annotations

from etv_hil.tools.runs.pool import chunks, run_unordered


def test_chunks_hold_every_job_once_in_order_with_its_index():
    jobs = list("abcdefg")
    assert chunks(jobs, 3) == [[(0, "a"), (1, "b"), (2, "c")], [(3, "d"), (4, "e"), (5, "f")], [(6, "g")]]
    assert chunks(jobs, 0) == [[(index, job)] for index, job in enumerate(jobs)]
    assert chunks([], 4) == []


def test_a_pool_running_chunks_gives_each_result_to_its_job(tmp_path):
    given: dict[int, int] = {}
    run_unordered(abs, [-index for index in range(11)], 2, given.__setitem__, chunk_size=4)
    assert given == {index: index for index in range(11)}
