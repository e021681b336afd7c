"""``drover evaluate``: run a policy for N episodes, report per-env figures, render a video.

No Ray cluster is started: the RLModule, the env-to-module connectors (with the observation filter's
statistics, frozen) and the module-to-env connectors are loaded from the checkpoint as RLlib's
``policy inference with connectors`` recipe does, and the env is built from the
``drover_experiment.json`` that ``drover train`` writes beside every checkpoint. An exported policy
(``--policy FILE.onnx``, see ``app.policy``) runs with onnxruntime, the env built from its sidecar; the
reference driver ``--policy idm`` (``envs.driving_reference``) needs no file. ``--set env.KEY=VALUE``
changes the env's settings for the evaluation.

Seeds: episode ``i`` resets with ``seed + i``, ``seed`` 1,000,000 by default; training envs are seeded
``seed + worker index`` (RLlib's offset for its own evaluation runners is also 1,000,000), so the
default evaluation scenarios are held out from training.

Per-env figures:
- every env: return and episode length (mean and std);
- Spider-v0: forward speed (x displacement ÷ episode time, m/s) and falls (terminated episodes);
- Driving-v0: collisions, speed ÷ limit, off-road, rule violations, jerk and emergency brakings, overall and by scenario
  kind (``app.driving_figures``), also as a markdown table beside the JSON report.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, SupportsFloat, cast

import numpy as np
import numpy.typing as npt

from app import driving_figures
from app.experiment import UsageError

VIDEO_SUFFIXES = (".mp4", ".gif")
REFERENCE_POLICIES = {"idm": "Driving-v0"}  # rule-based drivers -> the env they drive
HELD_OUT_SEED = 1_000_000


class EpisodeStats:
    """Accumulates one episode's figures from the env's ``info`` dicts (``reset_info``: the reset's)."""

    def __init__(self, env_name: str, dt: float, reset_info: dict[str, Any] | None = None) -> None:
        self.env_name, self.dt = env_name, dt
        self.ret, self.length = 0.0, 0
        self.x0: float = (reset_info or {}).get("x_position", 0.0)
        self.x = 0.0
        self.driving = (
            driving_figures.DrivingEpisode((reset_info or {}).get("scenario", {})) if env_name == "Driving-v0" else None
        )

    def step(self, reward: SupportsFloat, info: dict[str, Any]) -> None:
        self.ret += float(reward)
        self.length += 1
        if "x_position" in info:
            self.x = info["x_position"]
        if self.driving is not None and "speed" in info:
            self.driving.step(info)

    def summary(self, terminated: bool) -> dict[str, Any]:
        out: dict[str, Any] = {"return": self.ret, "length": self.length, "terminated": terminated}
        if self.env_name == "Spider-v0":
            out["forward_speed"] = (self.x - self.x0) / max(self.length * self.dt, 1e-9)
            out["fell"] = terminated
        elif self.driving is not None:
            out.update(self.driving.summary())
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
        out.update({k: v for k, v in driving_figures.aggregate(episodes).items() if k != "episodes"})
    out["per_episode"] = episodes
    return out


class _CheckpointActor:
    """Acts with a checkpoint's RLModule through its env-to-module / module-to-env connectors, keeping the
    episode the connectors read (the observation filter's statistics frozen)."""

    def __init__(self, checkpoint: Path, deterministic: bool) -> None:
        from app.policy.export import load_checkpoint

        self.policy = load_checkpoint(checkpoint)
        for piece in self.policy.env_to_module.connectors:
            if hasattr(piece, "freeze_stats"):
                piece.freeze_stats()
        self.explore = not deterministic
        self.experiment = self.policy.experiment

    def reset(self, env: Any, obs: Any, info: dict[str, Any]) -> None:
        from ray.rllib.env.single_agent_episode import SingleAgentEpisode

        self.episode = SingleAgentEpisode(
            observations=[obs], infos=[info], observation_space=env.observation_space, action_space=env.action_space
        )
        self.shared: dict[str, Any] = {}

    def act(self) -> Any:
        import torch
        from ray.rllib.core.columns import Columns

        module, episodes = self.policy.module, [self.episode]
        batch = self.policy.env_to_module(
            episodes=episodes, rl_module=module, explore=self.explore, shared_data=self.shared
        )
        with torch.no_grad():
            out = module.forward_exploration(batch) if self.explore else module.forward_inference(batch)
        out = self.policy.module_to_env(
            batch=out, episodes=episodes, rl_module=module, explore=self.explore, shared_data=self.shared
        )
        self._action = out.pop(Columns.ACTIONS)[0]
        self._extra = {k: v[0] for k, v in out.items() if k != Columns.ACTIONS_FOR_ENV}
        return out.get(Columns.ACTIONS_FOR_ENV, [self._action])[0]

    def observe(self, obs: Any, reward: float, info: dict[str, Any], terminated: bool, truncated: bool) -> None:
        self.episode.add_env_step(
            obs,
            self._action,
            reward,
            infos=info,
            terminated=terminated,
            truncated=truncated,
            extra_model_outputs=self._extra,
        )


class _ExportedActor:
    """Acts with an exported ONNX policy (``drover export``): raw observation in, env action out."""

    def __init__(self, path: Path, deterministic: bool, seed: int) -> None:
        from app.policy.onnx_policy import OnnxPolicy

        self.policy = OnnxPolicy(path)
        self.deterministic = deterministic
        self.rng = np.random.default_rng(seed)
        self.experiment = {"env": self.policy.spec["env"], "env_config": self.policy.spec["env_config"]}

    def reset(self, env: Any, obs: Any, info: dict[str, Any]) -> None:
        self.obs = obs

    def act(self) -> Any:
        return self.policy.act([self.obs], self.rng, self.deterministic)[0]

    def observe(self, obs: Any, reward: float, info: dict[str, Any], terminated: bool, truncated: bool) -> None:
        self.obs = obs


class _ReferenceActor:
    """A rule-based driver (``--policy idm``) acting on the env's own state."""

    def __init__(self, name: str, env_config: dict[str, Any]) -> None:
        self.experiment: dict[str, Any] = {"env": REFERENCE_POLICIES[name], "env_config": env_config}

    def reset(self, env: Any, obs: Any, info: dict[str, Any]) -> None:
        from envs.driving_reference import IdmMobilDriver

        self.driver = IdmMobilDriver(env.unwrapped)
        self.driver.reset()

    def act(self) -> Any:
        return self.driver.act()

    def observe(self, obs: Any, reward: float, info: dict[str, Any], terminated: bool, truncated: bool) -> None:
        pass


def evaluate(
    checkpoint: Path | None,
    episodes: int = 5,
    deterministic: bool = False,
    video: Path | None = None,
    seed: int = HELD_OUT_SEED,
    policy: Path | str | None = None,
    output: Path | None = None,
    env_overrides: dict[str, Any] | None = None,
    expected_env: str | None = None,
) -> dict[str, Any]:
    """Roll out ``episodes`` episodes of a checkpoint (or of an exported ``policy`` file, or of a reference
    driver named in :data:`REFERENCE_POLICIES`); the first one is recorded to ``video`` when given.
    ``expected_env``, when given, must name the env the policy was trained on (or the driver drives). With
    ``output``, the report so far is rewritten (atomically) after every episode, ``"complete": false``
    until the last: a long evaluation that is stopped keeps what it measured; a Driving-v0 report also
    gets its markdown table beside it (``.md``)."""
    import envs  # noqa: F401  (registers Spider-v0 / Driving-v0)
    from app.checkpoints import write_json_atomic
    from envs.user_envs import ensure_registered
    from envs.user_envs import make as make_env

    if (checkpoint is None) == (policy is None):
        raise UsageError("give one of --checkpoint DIR or --policy FILE.onnx")
    actor: _CheckpointActor | _ExportedActor | _ReferenceActor
    if checkpoint is not None:
        checkpoint = checkpoint.resolve()
        actor = _CheckpointActor(checkpoint, deterministic)
    elif isinstance(policy, str):
        actor = _ReferenceActor(policy, {})
    else:
        assert policy is not None
        actor = _ExportedActor(policy, deterministic, seed)
    env_name = actor.experiment["env"]
    if expected_env is not None and expected_env != env_name:
        source = f"--policy {policy}" if isinstance(policy, str) else "the policy"
        raise UsageError(f"--env {expected_env!r}: {source} drives {env_name!r} only")
    ensure_registered(env_name, actor.experiment.get("env_modules", []))
    render = {"render_mode": "rgb_array"} if video else {}  # user envs need not take render_mode
    env_config = {**actor.experiment["env_config"], **(env_overrides or {})}
    try:
        env = make_env(env_name, **render, **env_config)
    except (TypeError, ValueError) as err:
        raise UsageError(f"--set env.*: {err}") from None
    fps = int(env.metadata.get("render_fps", 30))
    dt = float(getattr(env.unwrapped, "dt", 1.0 / fps))  # seconds per env step
    frame_every = max(1, round(1.0 / (dt * fps)))
    frames: list[npt.ArrayLike] = []
    results = []
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
    for index in range(episodes):
        obs, info = env.reset(seed=seed + index)
        actor.reset(env, obs, info)
        stats = EpisodeStats(env_name, dt, info)
        terminated = truncated = False
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(actor.act())
            actor.observe(obs, float(reward), info, terminated, truncated)
            stats.step(reward, info)
            if video and index == 0 and (stats.length - 1) % frame_every == 0:
                frames.append(cast(np.ndarray, env.render()))  # an RGB array: render_mode="rgb_array"
        results.append(stats.summary(bool(terminated)))
        if output is not None and index + 1 < episodes:
            partial = _report(env_name, results, checkpoint, policy, deterministic, env_config, seed)
            write_json_atomic(output, {**partial, "complete": False})
    env.close()
    report = _report(env_name, results, checkpoint, policy, deterministic, env_config, seed)
    if video:
        write_video(video, frames, fps=min(fps, round(1.0 / (dt * frame_every))))
        report["video"] = str(video)
    report["complete"] = True
    if output is not None:
        write_json_atomic(output, report)
        if env_name == "Driving-v0":
            name = str(policy) if checkpoint is None else checkpoint.name
            output.with_suffix(".md").write_text(driving_figures.markdown_table({name: report}))
    return report


def _report(
    env_name: str,
    results: list,
    checkpoint: Path | None,
    policy: Path | str | None,
    deterministic: bool,
    env_config: dict[str, Any],
    seed: int,
) -> dict[str, Any]:
    report = aggregate(env_name, results)
    source = {"checkpoint": str(checkpoint)} if checkpoint is not None else {"policy": str(policy)}
    report.update({**source, "deterministic": deterministic, "env_config": env_config, "first_seed": seed})
    return report


def write_video(path: Path, frames: list[npt.ArrayLike], fps: int) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps, macro_block_size=8)


def format_report(report: dict[str, Any]) -> str:
    keys = [k for k in report if k not in ("per_episode", "checkpoint", "by_scenario", "env_config")]
    return "\n".join(f"{k}: {report[k]:.3f}" if isinstance(report[k], float) else f"{k}: {report[k]}" for k in keys)
