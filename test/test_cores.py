"""CoreShare: the async learner's torch threads, from the cores that nothing else wants."""

import subprocess
import sys
import time

import pytest
import torch

from serl_ros.core.cores import CoreShare, others_running


@pytest.mark.parametrize("cores, max_threads, others, want", [
    (2, 0, 0, 2),     # alone on 2 cores: both
    (2, 0, 1, 1),     # a rollout beside it: one
    (2, 0, 5, 1),     # never fewer than one
    (2, 1, 0, 1),     # torch_threads = 1 caps it
    (8, 4, 2, 4),     # 6 free cores, capped at 4
    (8, 4, 6, 2),     # 2 free cores
    (8, 0, 3, 5),     # 0 = all cores: 8 - 3
    (2, 0, None, 2),  # /proc cannot say: the maximum
])
def test_threads_for_worked_by_hand(cores, max_threads, others, want):
    assert CoreShare(max_threads, cores=cores).threads_for(others) == want


def test_adjust_sets_torch_threads_and_counts_chunks():
    before = torch.get_num_threads()
    seen = iter([0, 1, 1, 0])
    share = CoreShare(0, cores=2, probe=lambda: next(seen))
    try:
        got = []
        for _ in range(4):
            got.append(share.adjust())
            assert torch.get_num_threads() == got[-1]
        assert got == [2, 1, 1, 2]
        assert share.history == {2: 2, 1: 2}
    finally:
        torch.set_num_threads(before)


def test_others_running_sees_a_busy_process():
    child = subprocess.Popen([sys.executable, "-c", "import sys; print('go', flush=True)\nwhile True: pass"],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "go"
        time.sleep(0.05)
        counts = [others_running() for _ in range(20)]
        assert all(isinstance(c, int) and c >= 0 for c in counts)
        assert max(counts) >= 1, counts  # the spinning child is always runnable
    finally:
        child.kill()
        child.wait()
