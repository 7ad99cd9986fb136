"""ntdm.set_threads / ntdm.threads: torch's and Dr.Jit's CPU pools set from Python, restored after a block."""
import pytest
import torch

import ntdm


@pytest.fixture
def pools():
    """Restore both pools whatever a test does (the test workers run with one thread each)."""
    from ntdm.variant import mitsuba

    mitsuba()  # locates libLLVM before Dr.Jit's first import
    import drjit as dr

    before = torch.get_num_threads(), dr.thread_count()
    yield dr
    torch.set_num_threads(before[0])
    dr.set_thread_count(before[1])


def test_set_threads_sets_both_pools_and_one_keyword_overrides_the_shorthand(pools):
    dr = pools
    ntdm.set_threads(2)
    assert torch.get_num_threads() == 2 and dr.thread_count() == 2
    ntdm.set_threads(2, drjit=1)
    assert torch.get_num_threads() == 2 and dr.thread_count() == 1
    ntdm.set_threads(torch=1)  # Dr.Jit's pool is left as it is
    assert torch.get_num_threads() == 1 and dr.thread_count() == 1
    assert ntdm.get_threads() == {"torch": 1, "drjit": 1}


def test_the_block_restores_each_pool_it_changed_and_leaves_the_other(pools):
    dr = pools
    ntdm.set_threads(torch=2, drjit=2)
    with ntdm.threads(torch=1):
        assert torch.get_num_threads() == 1 and dr.thread_count() == 2
        with ntdm.threads(drjit=1):
            assert dr.thread_count() == 1
        assert dr.thread_count() == 2
    assert torch.get_num_threads() == 2 and dr.thread_count() == 2
    with pytest.raises(KeyError), ntdm.threads(1):  # restored on an exception too
        assert torch.get_num_threads() == 1 and dr.thread_count() == 1
        raise KeyError("inside")
    assert torch.get_num_threads() == 2 and dr.thread_count() == 2


@pytest.mark.parametrize(("kwargs", "name"), [({"n": 0}, "n"), ({"torch": -1}, "torch"), ({"drjit": 1.5}, "drjit"),
                                              ({"torch": True}, "torch")])
def test_a_bad_count_is_refused_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}: expected None or an integer >= 1"):
        ntdm.set_threads(**kwargs)
    with pytest.raises(ValueError, match=rf"^{name}: expected None or an integer >= 1"):
        with ntdm.threads(**kwargs):
            pass
