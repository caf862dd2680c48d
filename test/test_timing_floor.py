"""benchmarks/timing_floor.py's arithmetic: GO's GEMM work per member and step, worked out by hand, and the floor
model's two formulas on hand-made numbers."""

import math
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "benchmarks"))
from timing_floor import floor_ratio, go_step_flops, needed_rate  # noqa: E402


def test_go_step_flops_by_hand():
    # obs 2, act 1, one hidden layer of 3, one state. Multiply-adds: actor forward 2*3 + 3*1 = 9; Q1 forward
    # (3 inputs) 3*3 + 3*1 = 12; Q1's gradient to the action: the first layer's action column only, 3*1 = 3
    # (no hidden-to-hidden layer; none for the output layer); actor backward: weight gradients 6 + 3 = 9, the
    # output layer's input gradient 3 = 12. 36 multiply-adds = 72 FLOPs.
    assert go_step_flops(2, 1, (3,), 1) == 72
    # two hidden layers (3, 4), obs 2, act 1, batch 2: actor forward 2*3 + 3*4 + 4*1 = 22; Q1 forward 3*3 + 3*4 +
    # 4*1 = 25; Q1 to the action 3*4 + 3*1 = 15; actor backward: weights 22, inputs of layers 2, 3: 12 + 4 = 16.
    # 100 multiply-adds per state, 2 states: 400 FLOPs.
    assert go_step_flops(2, 1, (3, 4), 2) == 400
    # Hopper 256-256, batch 256: 69,120 + 69,376 + (65,536 + 768) + (69,120 + 66,304) = 340,224 per state
    assert go_step_flops(11, 3, (256, 256), 256) == 2 * 256 * 340_224
    with pytest.raises(ValueError, match="hidden layer"):
        go_step_flops(2, 1, (), 1)


def test_floor_and_needed_rate_by_hand():
    # TD3: 1000 s for 100,000 frames and updates (0.01 s each); SERL-OS-EF: 100,000 frames, 99,000 updates
    # (990 s at TD3's cost) and 5 TFLOP of GO at 100 GFLOP/s (50 s): 1040 s, 1.04x TD3's seconds per frame.
    args = (1000.0, 100_000, 100_000.0, 100_000, 99_000.0, 5e12)
    assert floor_ratio(*args, 1e11) == pytest.approx(1.04)
    # 1.05x leaves 1050 - 990 = 60 s for GO: 5e12 / 60 FLOP/s
    assert needed_rate(*args, 1.05) == pytest.approx(5e12 / 60)
    assert floor_ratio(*args, needed_rate(*args, 1.05)) == pytest.approx(1.05)
    # a goal the updates alone miss (0.98x: 980 s < 990 s) needs an infinite rate
    assert math.isinf(needed_rate(*args, 0.98))
