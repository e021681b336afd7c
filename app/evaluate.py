"""``drover evaluate``: run a checkpointed policy for N episodes, report per-env figures, render a video.

No Ray cluster is started: the RLModule, the env-to-module connectors (with the observation filter's
statistics) and the module-to-env connectors are loaded from the checkpoint as RLlib's
``policy inference with connectors`` recipe does, and the env is built from the
``drover_experiment.json`` that ``drover train`` writes beside every checkpoint.

Per-env figures:
- every env: return and episode length (mean and std);
- Spider-v0: forward speed (x displacement ÷ episode time, m/s) and falls (terminated episodes);
- Driving-v0: collision rate (episodes ending in a crash), mean speed (m/s) and traffic violations
  (unsignalled lane changes + times the ego starts speeding) per km driven.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from app.experiment import EXPERIMENT_FILE, UsageError

VIDEO_SUFFIXES = (".mp4", ".gif")


def check_checkpoint(path: Path) -> dict[str, Any]:
    """The experiment a checkpoint belongs to; UsageError (one line) if ``path`` is not one of ours."""
    if not (path / "rllib_checkpoint.json").exists():
        raise UsageError(f"--checkpoint {str(path)!r}: not an RLlib checkpoint directory (no rllib_checkpoint.json)")
    if not (path / EXPERIMENT_FILE).exists():
        raise UsageError(f"--checkpoint {str(path)!r}: no {EXPERIMENT_FILE} (was it written by drover train?)")
    return json.loads((path / EXPERIMENT_FILE).read_text())


class EpisodeStats:
    """Accumulates one episode's figures from the env's ``info`` dicts."""

    def __init__(self, env_name: str, dt: float) -> None:
        self.env_name, self.dt = env_name, dt
        self.ret, self.length = 0.0, 0
        self.x0: float | None = None
        self.x = 0.0
        self.speed_sum = 0.0
        self.violations = 0
        self.was_speeding = False
        self.crashed = False
        self.distance = 0.0

    def step(self, reward: float, info: dict[str, Any]) -> None:
        self.ret += float(reward)
        self.length += 1
        if "x_position" in info:
            self.x = info["x_position"]
        if "speed" in info:
            self.speed_sum += info["speed"]
            speeding = bool(info.get("speeding", False))
            self.violations += int(bool(info.get("unsignalled_lane_change", False)))
            self.violations += int(speeding and not self.was_speeding)
            self.was_speeding = speeding
            self.crashed |= bool(info.get("crashed", False))
            self.distance = float(info.get("distance", self.distance))

    def summary(self, terminated: bool) -> dict[str, Any]:
        out: dict[str, Any] = {"return": self.ret, "length": self.length, "terminated": terminated}
        if self.env_name == "Spider-v0":
            out["forward_speed"] = (self.x - (self.x0 or 0.0)) / max(self.length * self.dt, 1e-9)
            out["fell"] = terminated
        elif self.env_name == "Driving-v0":
            out["crashed"] = self.crashed
            out["mean_speed"] = self.speed_sum / max(self.length, 1)
            out["violations"] = self.violations
            out["distance_m"] = self.distance
        return out


def aggregate(env_name: str, episodes: list[dict[str, Any]]) -> dict[str, Any]:
    returns = np.array([e["return"] for e in episodes])
    lengths = np.array([e["length"] for e in episodes])
    out: dict[str, Any] = {
        "env": env_name,
        "episodes": len(episodes),
        "episode_return_mean": float(returns.mean()),
        "episode_return_std": float(returns.std()),
        "episode_len_mean": float(lengths.mean()),
    }
    if env_name == "Spider-v0":
        out["forward_speed_mean"] = float(np.mean([e["forward_speed"] for e in episodes]))
        out["falls"] = int(sum(e["fell"] for e in episodes))
    elif env_name == "Driving-v0":
        km = sum(e["distance_m"] for e in episodes) / 1000.0
        out["collision_rate"] = float(np.mean([e["crashed"] for e in episodes]))
        out["mean_speed"] = float(np.mean([e["mean_speed"] for e in episodes]))
        out["violations_per_km"] = sum(e["violations"] for e in episodes) / km if km > 0 else math.nan
    out["per_episode"] = episodes
    return out


def evaluate(
    checkpoint: Path,
    episodes: int = 5,
    deterministic: bool = False,
    video: Path | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Roll out ``episodes`` episodes; the first one is recorded to ``video`` when given."""
    import gymnasium as gym
    import torch
    from ray.rllib.connectors.env_to_module import EnvToModulePipeline
    from ray.rllib.connectors.module_to_env import ModuleToEnvPipeline
    from ray.rllib.core import (
        COMPONENT_ENV_RUNNER,
        COMPONENT_ENV_TO_MODULE_CONNECTOR,
        COMPONENT_LEARNER,
        COMPONENT_LEARNER_GROUP,
        COMPONENT_MODULE_TO_ENV_CONNECTOR,
        COMPONENT_RL_MODULE,
        DEFAULT_MODULE_ID,
    )
    from ray.rllib.core.columns import Columns
    from ray.rllib.core.rl_module.rl_module import RLModule
    from ray.rllib.env.single_agent_episode import SingleAgentEpisode

    import envs  # noqa: F401  (registers Spider-v0 / Driving-v0)

    checkpoint = checkpoint.resolve()  # RLlib reads relative paths as URIs
    spec = check_checkpoint(checkpoint)
    env_name = spec["env"]
    runner_dir = checkpoint / COMPONENT_ENV_RUNNER
    env_to_module = EnvToModulePipeline.from_checkpoint(runner_dir / COMPONENT_ENV_TO_MODULE_CONNECTOR)
    module_to_env = ModuleToEnvPipeline.from_checkpoint(runner_dir / COMPONENT_MODULE_TO_ENV_CONNECTOR)
    module_dir = checkpoint / COMPONENT_LEARNER_GROUP / COMPONENT_LEARNER / COMPONENT_RL_MODULE / DEFAULT_MODULE_ID
    module = RLModule.from_checkpoint(module_dir)
    module.eval()

    env = gym.make(env_name, render_mode="rgb_array" if video else None, **spec["env_config"])
    fps = int(env.metadata.get("render_fps", 30))
    dt = float(getattr(env.unwrapped, "dt", 1.0 / fps))  # seconds per env step
    frame_every = max(1, round(1.0 / (dt * fps)))
    frames: list[np.ndarray] = []
    results = []
    for index in range(episodes):
        obs, info = env.reset(seed=seed + index)
        episode = SingleAgentEpisode(
            observations=[obs], infos=[info], observation_space=env.observation_space, action_space=env.action_space
        )
        stats = EpisodeStats(env_name, dt)
        stats.x0 = info.get("x_position", 0.0)
        terminated = truncated = False
        shared: dict[str, Any] = {}
        while not (terminated or truncated):
            batch = env_to_module(episodes=[episode], rl_module=module, explore=not deterministic, shared_data=shared)
            with torch.no_grad():
                out = module.forward_inference(batch) if deterministic else module.forward_exploration(batch)
            out = module_to_env(
                batch=out, episodes=[episode], rl_module=module, explore=not deterministic, shared_data=shared
            )
            action = out.pop(Columns.ACTIONS)[0]
            action_for_env = out.pop(Columns.ACTIONS_FOR_ENV, [action])[0]
            obs, reward, terminated, truncated, info = env.step(action_for_env)
            episode.add_env_step(
                obs,
                action,
                reward,
                infos=info,
                terminated=terminated,
                truncated=truncated,
                extra_model_outputs={k: v[0] for k, v in out.items()},
            )
            stats.step(reward, info)
            if video and index == 0 and (stats.length - 1) % frame_every == 0:
                frames.append(env.render())
        results.append(stats.summary(bool(terminated)))
    env.close()
    report = aggregate(env_name, results)
    report.update({"checkpoint": str(checkpoint), "deterministic": deterministic})
    if video:
        write_video(video, frames, fps=min(fps, round(1.0 / (dt * frame_every))))
        report["video"] = str(video)
    return report


def write_video(path: Path, frames: list[np.ndarray], fps: int) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps, macro_block_size=8)


def format_report(report: dict[str, Any]) -> str:
    keys = [k for k in report if k not in ("per_episode", "checkpoint")]
    return "\n".join(f"{k}: {report[k]:.3f}" if isinstance(report[k], float) else f"{k}: {report[k]}" for k in keys)
