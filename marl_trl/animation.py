"""``marl_trl.render`` (``marl-trl render``): an animated GIF of a policy's greedy episodes on one of our particle
envs (navigation, simple_spread, simple_tag: the cores that draw themselves, :mod:`envs.core.render`).

Episode ``i`` of a GIF is the first episode of row ``i`` of an env with ``episodes`` rows seeded with ``seed``, as
in the held-out protocol: every policy rendered with the same ``seed`` and ``episodes`` faces the same initial
states, so ``render("random", ...)`` beside ``render(checkpoint, ...)`` shows a random and a trained policy on the
same episodes. Each frame is the env's own drawing under a two-line caption (the step, the episode, the policy and
the return so far as the evaluations count it: the agents' mean reward summed over the episode, per group). An
episode of ``T`` steps gives ``T + 1`` frames (its initial state, then one per step; ``max_steps`` cuts it short)
and its last frame is held for :data:`HOLD_MS`.

>>> import os, tempfile
>>> from PIL import Image
>>> gif = render("random", "navigation", os.path.join(tempfile.mkdtemp(), "random.gif"), episodes=2, max_steps=3)
>>> Image.open(gif).n_frames
8
"""

from __future__ import annotations

import copy
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from .algorithms.export import POLICY_FORMAT, load_policy
from .algorithms.registry import policy_from_checkpoint
from .checkpoint import atomic_file, load_checkpoint, run_checkpoint
from .environments import DEFAULT_MAX_EPISODE_STEPS, MultiAgentCoreEnv, episode_limit, innermost, make_env
from .envs import BatchedCore, core_class, list_envs
from .evaluation.baselines import make_policy
from .evaluation.episodes import reward_groups
from .nn.recurrent import recurrent_env

__all__ = ["DEFAULT_FPS", "HOLD_MS", "render", "renderable_envs"]

#: frames per second of a GIF (navigation's 25-step episode lasts about three seconds)
DEFAULT_FPS = 8
#: how long the last frame of every episode stays on screen, in milliseconds
HOLD_MS = 800


def renderable_envs() -> list[str]:
    """The registered envs whose core draws itself (``BatchedCore.render``)."""
    return [n for n in list_envs() if core_class(n).render is not BatchedCore.render]


def render(policy_or_checkpoint: TensorDictModuleBase | str | os.PathLike, env: str | EnvBase | None = None,
           path: str | os.PathLike = "rollout.gif", episodes: int = 1, seed: int = 0, max_steps: int | None = None,
           fps: float = DEFAULT_FPS, *, env_kwargs: dict | None = None, size: int = 256,
           label: str | None = None) -> Path:
    """Write an animated GIF of ``episodes`` greedy episodes of a policy to ``path``; returns the path.

    Args:
        policy_or_checkpoint: a TorchRL policy module (``TrainResult.policy``, ``marl_trl.load_policy(...)``), the
            path of a checkpoint, a policy file (``marl-trl export``) or a run folder holding ``checkpoint.pt``
            (its algorithm, config and env are rebuilt from it), or ``"random"`` (uniform random actions, seeded
            with ``seed``).
        env: a registered env name (with ``env_kwargs``) or an env of ours (``marl_trl.make_env(...)``, with at least
            ``episodes`` rows; episode ``i`` is its row ``i``); default: the checkpoint's env.
        path: the GIF to write; it must end in ``.gif`` and its folder must exist.
        episodes: episodes shown one after the other.
        seed: seed of the env (the initial states) and of the random policy.
        max_steps: the most steps shown of an episode; ``None``: the whole episode (the env's own limit).
        fps: frames per second.
        env_kwargs: arguments of a registered env (a checkpoint's own are kept, these win).
        size: height and width of the env's drawing in pixels, at least 64 (the caption adds a strip above it).
        label: the policy's name in the caption (default: the algorithm, ``"random"`` or ``"policy"``).

    Raises:
        ValueError: a bad argument or path, an env without a renderer, a checkpoint of another env layout.
        TypeError: a policy or env of an unexpected type.
    """
    path = _check_path(path)
    _check_int("episodes", episodes, 1)
    _check_int("size", size, 64)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise TypeError(f"seed must be an int, got {seed!r}.")
    if max_steps is not None:
        _check_int("max_steps", max_steps, 1)
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= 100:
        raise ValueError(f"fps must be a number in (0, 100] (a GIF frame lasts at least 10 ms), got {fps!r}.")
    policy, env, name = _resolve(policy_or_checkpoint, env, dict(env_kwargs or {}), episodes, seed)
    core = _core_of(env)
    if env.batch_size.numel() < episodes:
        raise ValueError(f"{episodes} episodes need an env of at least {episodes} rows (episode i is row i), got "
                         f"batch size {list(env.batch_size)}; pass the env's name, or make_env(name, "
                         f"num_envs={episodes}).")
    if any(p.device.type != "cpu" for p in policy.parameters()):  # the numpy env steps on the CPU
        policy = copy.deepcopy(policy).to("cpu")
    env = recurrent_env(env, policy)
    limit = episode_limit(env) or DEFAULT_MAX_EPISODE_STEPS
    steps = min(max_steps, limit) if max_steps is not None else limit
    shown = _play(policy, env, core, episodes, seed, steps, _Caption(label or name, episodes, steps, size), size)
    images, durations = [], []
    for frames in shown:  # one episode after the other, its last frame held
        images += frames
        durations += [round(1000 / fps)] * (len(frames) - 1) + [max(round(1000 / fps), HOLD_MS)]
    with atomic_file(path) as tmp:  # written whole, then renamed: never half a GIF at ``path``
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=0)
    return path


# ----------------------------------------------------------------------------------------------------- arguments
def _check_int(name: str, value, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}.")


def _check_path(path) -> Path:
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a file path ending in .gif, got {type(path).__name__}.")
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"path {str(path)!r} is a folder; give the GIF's file name, e.g. "
                         f"{str(path / 'rollout.gif')!r}.")
    if path.suffix.lower() != ".gif":
        raise ValueError(f"path must end in .gif (render writes an animated GIF), got {str(path)!r}; e.g. "
                         f"{str(path.with_suffix('.gif'))!r}.")
    if not path.parent.is_dir():
        raise ValueError(f"the folder of {str(path)!r} does not exist; create it first (mkdir -p {path.parent}) or "
                         f"write the GIF elsewhere.")
    return path


def _stored(path: Path) -> dict:
    """What a checkpoint or policy file holds, read cheaply (its tensors memory-mapped, not loaded), to learn its
    format and env; ``{}`` if unreadable (``load_checkpoint`` then says why)."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError, ValueError):
        return {}  # load_checkpoint reads it again and names the problem
    return data if isinstance(data, dict) else {}


def _make(env, env_kwargs: dict, rows: int, seed: int) -> EnvBase:
    """The env to play on: built from a name, or the env of ours given; checked to draw itself."""
    if isinstance(env, str):
        env = make_env(env, num_envs=rows, seed=seed, **env_kwargs)
    elif env_kwargs:
        raise ValueError("env_kwargs only apply to a registered env name; configure an env of ours before passing it.")
    elif not isinstance(env, EnvBase):
        raise TypeError(f"env must be a registered env name ({list_envs()}) or an env of ours "
                        f"(marl_trl.make_env(...)), got {type(env).__name__}.")
    core = _core_of(env)
    if type(core).render is BatchedCore.render:
        raise ValueError(f"env {core.name!r} has no renderer (its core draws nothing); the envs that draw themselves "
                         f"are {renderable_envs()}.")
    return env


def _resolve(source, env, env_kwargs: dict, rows: int, seed: int) -> tuple[TensorDictModuleBase, EnvBase, str]:
    """``(policy, env, name)`` of what ``render`` was given."""
    if isinstance(source, str) and source == "random":
        if env is None:
            raise ValueError("the random policy needs an env: render('random', 'navigation', ...) (marl-trl render "
                             "random --env navigation).")
        env = _make(env, env_kwargs, rows, seed)
        return make_policy("random", env, seed=seed), env, "random"
    if isinstance(source, TensorDictModuleBase):
        if env is None:
            raise ValueError("a policy module needs env= (a registered env name or an env of ours) to be rendered on.")
        return source, _make(env, env_kwargs, rows, seed), "policy"
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(f"policy_or_checkpoint must be a TorchRL policy module, the path of a checkpoint, policy file "
                        f"or run folder, or 'random'; got {type(source).__name__}.")
    path = run_checkpoint(source)
    if not path.is_file():
        raise ValueError(f"{path} does not exist; expected a run folder, a checkpoint (marl_trl.train), a policy file "
                         f"(marl-trl export) or 'random'.")
    data = _stored(path)
    if data.get("format") != POLICY_FORMAT:  # a checkpoint, read in full (a bad file: a ValueError naming why)
        data = load_checkpoint(path)
    stored_env, stored_kwargs = data.get("env_name"), dict(data.get("env_kwargs") or {})
    if env is None or (isinstance(env, str) and env == stored_env):
        if stored_env is None and env is None:
            raise ValueError(f"{path} is of a run on a given env (not a registered one); pass env=, an env of ours of "
                             f"the layout it was trained on.")
        env, env_kwargs = stored_env, {**stored_kwargs, **env_kwargs}
    env = _make(env, env_kwargs, rows, seed)
    if data.get("format") == POLICY_FORMAT:
        return load_policy(path, env), env, str(data.get("algorithm", "policy"))
    return policy_from_checkpoint(data, env, path=path)[0], env, str(data["algorithm"])


def _core_of(env: EnvBase) -> BatchedCore:
    inner = innermost(env)  # under TransformedEnv layers
    if not isinstance(inner, MultiAgentCoreEnv):
        raise TypeError(f"render draws our own envs (marl_trl.make_env(name), names {renderable_envs()}); "
                        f"{type(inner).__name__} has no core to draw.")
    return inner.core


# ------------------------------------------------------------------------------------------------- the episodes
class _Caption:
    """Draws a frame: the env's picture under a white strip of two text lines."""

    def __init__(self, label: str, episodes: int, steps: int, size: int) -> None:
        from PIL import ImageFont

        self.label, self.episodes, self.steps = label, episodes, steps
        self.font = ImageFont.load_default(size=max(8, size // 22))
        self.line = max(8, size // 22) + 4
        self.height = 2 * self.line + 4

    def __call__(self, picture: np.ndarray, episode: int, step: int, returns: dict[str, float]):
        from PIL import Image, ImageDraw

        h, w = picture.shape[:2]
        image = Image.new("RGB", (w, h + self.height), "white")
        image.paste(Image.fromarray(picture), (0, self.height))
        draw = ImageDraw.Draw(image)
        ret = (f"return {next(iter(returns.values())):.2f}" if len(returns) == 1 else
               "return " + ", ".join(f"{g} {v:.1f}" for g, v in returns.items()))
        # the step comes first, so it shows on the narrowest frame: no two frames are alike, and the GIF writer,
        # which merges a frame into the previous one when they are, keeps one frame per state
        draw.text((4, 2), f"step {step}/{self.steps} · episode {episode + 1}/{self.episodes}", fill=(20, 20, 20),
                  font=self.font)
        draw.text((4, 2 + self.line), f"{self.label} · {ret}", fill=(20, 20, 20), font=self.font)
        draw.line([(0, self.height - 1), (w, self.height - 1)], fill=(180, 180, 180))
        return image


@torch.no_grad()
def _play(policy, env: EnvBase, core: BatchedCore, episodes: int, seed: int, steps: int, caption: _Caption,
          size: int) -> list[list]:
    """The frames (PIL images) of the first episode of each of rows ``0 .. episodes - 1``, one list per episode. All
    rows step at once; a row's frames stop when its episode ends (its later steps are not shown)."""
    rows = env.batch_size.numel()
    groups = reward_groups(env)
    returns = {g: np.zeros(episodes) for g in groups}
    env.set_seed(seed)

    def frame(i: int, t: int):
        return caption(core.render(index=i, size=size), i, t, {g: float(r[i]) for g, r in returns.items()})

    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        shown: list[list] = [[frame(i, 0)] for i in range(episodes)]
        active = np.ones(episodes, dtype=bool)
        for t in range(1, steps + 1):
            td = env.step(policy(td))
            nxt = td.get("next")
            for g, key in groups.items():  # the agents' mean reward of each row: [rows]
                r = nxt.get(key).reshape(rows, -1).float().mean(-1).numpy()[:episodes]
                returns[g][active] += r[active]
            for i in np.flatnonzero(active):
                shown[i].append(frame(i, t))
            active &= ~nxt.get("done").reshape(rows, -1).any(-1).numpy()[:episodes]
            if not active.any():
                break
            td = step_mdp(td)  # rows whose episode ended step on unseen (no reset): only first episodes are shown
    return shown
