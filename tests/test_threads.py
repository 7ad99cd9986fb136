"""ntdm.set_threads: the one place that sets torch's and Dr.Jit's thread counts, as a call or
as a context that restores them."""
import drjit as dr
import pytest
import torch

import ntdm


@pytest.fixture
def counts():
    """The counts before the test, restored after it whatever it did."""
    before = torch.get_num_threads(), dr.thread_count()
    yield before
    torch.set_num_threads(before[0])
    dr.set_thread_count(before[1])


def test_a_context_sets_both_counts_and_restores_them(counts):
    torch_before, drjit_before = counts
    with ntdm.set_threads(torch=1, drjit=1):
        assert (torch.get_num_threads(), dr.thread_count()) == (1, 1)
    assert (torch.get_num_threads(), dr.thread_count()) == (torch_before, drjit_before)


def test_an_error_inside_still_restores(counts):
    with pytest.raises(KeyError), ntdm.set_threads(torch=1, drjit=2):
        raise KeyError("inside")
    assert (torch.get_num_threads(), dr.thread_count()) == counts


def test_a_plain_call_sets_them_for_good_and_none_leaves_one_alone(counts):
    ntdm.set_threads(drjit=1)
    assert dr.thread_count() == 1 and torch.get_num_threads() == counts[0]
    ntdm.set_threads(torch=1)
    assert torch.get_num_threads() == 1 and dr.thread_count() == 1


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_a_count_that_is_no_positive_int_is_refused_by_name(bad, counts):
    with pytest.raises(ValueError, match=r"set_threads: drjit: expected a positive int or None"):
        ntdm.set_threads(drjit=bad)
    assert (torch.get_num_threads(), dr.thread_count()) == counts
