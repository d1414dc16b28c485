import pytest

from sa_moe.runtime.threads import ThreadsError, streaming_threads


def test_auto_takes_one_thread_on_small_hosts_and_half_the_cores_on_big_ones():
    assert [streaming_threads("auto", cores=c) for c in (1, 2, 4, 6, 16, 64)] == [1, 1, 1, 3, 8, 8]
    assert streaming_threads(3) == 3 and streaming_threads("2") == 2


@pytest.mark.parametrize("bad", [0, -1, "two", "1.5", None])
def test_bad_thread_counts_are_refused_by_name(bad):
    with pytest.raises(ThreadsError, match=rf"threads={bad!r}: give 'auto' or a positive number"):
        streaming_threads(bad)
