"""The trainer's exploration schedule (``advance_schedule``) ends where TorchRL's own ``step`` ends, whatever the
batch sizes, and skips the no-op steps after the end."""

import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.data import Bounded, Categorical
from torchrl.modules import AdditiveGaussianModule, EGreedyModule, OrnsteinUhlenbeckProcessModule

from marl_trl.algorithms.base import ScheduleGroup, advance_schedule


def _modules():
    spec = Bounded(-1.0, 1.0, shape=(2,))
    return [EGreedyModule(Categorical(5), eps_init=1.0, eps_end=0.05, annealing_num_steps=997),
            AdditiveGaussianModule(spec, sigma_init=0.9, sigma_end=0.1, annealing_num_steps=1_003),
            OrnsteinUhlenbeckProcessModule(spec, eps_init=1.0, eps_end=0.2, annealing_num_steps=1_000)]


def _value(module) -> torch.Tensor:
    return (module.sigma if isinstance(module, AdditiveGaussianModule) else module.eps).clone()


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(1, 700), min_size=1, max_size=8))
def test_advance_schedule_matches_torchrl_step_bit_for_bit(chunks):
    for ours, theirs in zip(_modules(), _modules()):
        for frames in chunks:
            theirs.step(frames)
            advance_schedule(ours, frames)
            assert torch.equal(_value(ours), _value(theirs)), (type(ours).__name__, chunks)


def test_schedule_group_advances_each_module_and_stops_at_the_end():
    group, reference = ScheduleGroup(_modules()), _modules()
    for module in reference:
        module.step(1_500)
    group.step(1_500)
    for ours, theirs in zip(group, reference):
        assert torch.equal(_value(ours), _value(theirs))
        assert float(_value(ours)) == float(getattr(ours, "sigma_end", getattr(ours, "eps_end", None)))


def test_frames_after_the_end_cost_nothing():
    module = _modules()[0]
    real_step, stepped = module.step, []

    def counting_step(frames=1):  # TorchRL's step loops once per frame: count the frames handed to it
        stepped.append(frames)
        real_step(frames)

    module.step = counting_step
    advance_schedule(module, 1_000)  # past the 997-step schedule
    assert 997 <= sum(stepped) <= 1_000 and float(module.eps) == float(module.eps_end)
    stepped.clear()
    module.step = stepped.append  # from here a step only records (a real one of 10M frames runs for minutes)
    advance_schedule(module, 10_000_000)  # TorchRL's step would run 10M iterations
    assert sum(stepped) == 0, f"frames after the end went to TorchRL's per-frame loop: {stepped}"
    assert float(module.eps) == float(module.eps_end)
