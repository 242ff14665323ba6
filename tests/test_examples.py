"""The example scripts run."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_custom_loop_trains_a_few_iterations():
    result = load("custom_loop").main(iterations=3, num_envs=8)
    before, after = result["probe_loss"]  # the loss on the first collected batch, before and after 12 updates
    assert math.isfinite(result["mean"]) and math.isfinite(before) and before > 0
    # measured after/before: 0.25 for seed 0, 0.12-0.35 over seeds 0-11; exactly 1 without optimizer.step()
    assert after < 0.5 * before, (before, after)
