"""``logger=``: the TorchRL loggers by name (``"csv"``, ``"tensorboard"``, ``"wandb"``) and any
``torchrl.record.loggers.Logger`` instance, used as given; W&B offline writes its run under the run folder and
touches no network; marl_trl imports without wandb."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest
from torchrl.record.loggers import Logger

import marl_trl
from marl_trl import RunConfig
from marl_trl.cli import _parser

TINY = dict(env="two_step", total_frames=64, num_envs=16, frames_per_batch=32, batch_size=16, updates_per_batch=1,
            eval_episodes=4, heldout_episodes=8, progress=False, preset=None, hidden_sizes=(16,))


class RecordingLogger(Logger):
    """Keeps every ``log_scalar`` call, and whether anything closed it."""

    def __init__(self):
        self.calls, self.closed = [], False
        super().__init__(exp_name="recording", log_dir="")

    def _create_experiment(self):
        return None

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        self.calls.append((name, value, step))

    def log_video(self, name, video, step=None, **kwargs) -> None:
        raise AssertionError("the trainer logs no video")

    def log_hparams(self, cfg) -> None:
        pass

    def log_histogram(self, name, data, **kwargs) -> None:
        pass

    def shutdown(self, timeout=None) -> None:
        self.closed = True

    def __repr__(self) -> str:
        return "RecordingLogger()"


@pytest.mark.parametrize("log_dir", ["folder", False])
def test_a_given_logger_instance_receives_the_runs_scalars_and_stays_open(tmp_path, log_dir):
    logger = RecordingLogger()
    result = marl_trl.train("vdn", logger=logger, log_dir=tmp_path / log_dir if log_dir else False, **TINY)
    evals = [(h["frames"], h["eval/episode_return"]) for h in result.history if "eval/episode_return" in h]
    logged = [(step, value) for name, value, step in logger.calls if name == "eval/episode_return"]
    assert evals and logged == evals  # every periodic evaluation, at its frames
    assert {"train/episode_return", "perf/fps"} <= {name for name, _, _ in logger.calls}
    if log_dir:
        assert ("final/eval_return", result.eval_return, 64) in logger.calls
    assert not logger.closed  # the caller's logger: the run leaves it open


@pytest.fixture
def offline_wandb(tmp_path, monkeypatch):
    """W&B in offline mode with every folder of its own in ``tmp_path``, and any connection from this process to a
    non-local address recorded and refused."""
    for var, value in {"WANDB_MODE": "offline", "WANDB_SILENT": "true", "WANDB_DIR": tmp_path / "wandb-dir",
                       "WANDB_CACHE_DIR": tmp_path / "wandb-cache", "WANDB_CONFIG_DIR": tmp_path / "wandb-config",
                       "WANDB_DATA_DIR": tmp_path / "wandb-data", "WANDB_CONSOLE": "off"}.items():
        monkeypatch.setenv(var, str(value))
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    attempts = []
    real_connect = socket.socket.connect

    def local_only(sock, address):
        host = address[0] if isinstance(address, tuple) else address
        if sock.family != socket.AF_UNIX and host not in ("127.0.0.1", "::1", "localhost"):
            attempts.append(address)
            raise OSError(f"test_loggers: no network, refused {address}")
        return real_connect(sock, address)

    monkeypatch.setattr(socket.socket, "connect", local_only)
    return attempts


def test_wandb_offline_writes_one_run_per_train_call_under_its_run_folder_and_no_network(tmp_path, offline_wandb):
    runs = [marl_trl.train("vdn", seed=seed, logger="wandb", log_dir=tmp_path / f"run{seed}", **TINY)
            for seed in (0, 1)]
    ids = []
    for result in runs:
        (run_file,) = (Path(result.log_dir) / "wandb").glob("offline-run-*/run-*.wandb")
        data = run_file.read_bytes()
        assert b"eval/episode_return" in data and b"final/eval_return" in data
        ids.append(run_file.stem)
    assert ids[0] != ids[1]  # the second train() made its own W&B run, not the first one again
    assert not (tmp_path / "wandb-dir").exists() or not any((tmp_path / "wandb-dir").rglob("*.wandb"))
    assert offline_wandb == []


def test_the_logger_setting_takes_names_and_logger_instances_and_says_what_it_wanted():
    assert RunConfig(logger="wandb").logger == "wandb"
    instance = RecordingLogger()
    assert RunConfig(logger=instance).logger is instance
    with pytest.raises(TypeError, match=r"got the class RecordingLogger; pass RecordingLogger\(\.\.\.\) instead"):
        RunConfig(logger=RecordingLogger)
    with pytest.raises(TypeError, match="Logger instance, got int"):
        RunConfig(logger=3)
    with pytest.raises(ValueError, match=r"logger must be one of \('csv', 'tensorboard', 'wandb', None\)"):
        RunConfig(logger="wandbb")
    assert _parser().parse_args(["train", "vdn", "--logger", "wandb"]).logger == "wandb"
    assert _parser().parse_args(["sweep", "vdn", "--env", "two_step", "--logger", "wandb"]).logger == "wandb"


def test_marl_trl_imports_without_wandb_and_logger_wandb_then_says_how_to_install_it(tmp_path):
    code = f"""
import sys
sys.modules["wandb"] = None  # as if wandb were not installed
import marl_trl
from marl_trl.trainer.reporting import make_logger
marl_trl.RunConfig(logger="wandb")
try:
    make_logger("wandb", {str(tmp_path)!r})
except ImportError as exc:
    print("ImportError:", exc)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ImportError: logger='wandb' needs the wandb package" in out.stdout
    assert "pip install 'marl-trl[wandb]'" in out.stdout
