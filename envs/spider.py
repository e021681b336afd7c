"""``Spider-v0``: an 18-actuator MuJoCo hexapod that must learn to run forward (+x).

Model (``assets/spider.xml``): an ellipsoid torso on a free joint and six legs at 30°, 90°, …, 330°,
each with a hip-yaw, a hip-pitch and a knee hinge driven by a position servo (kp 60, kv 3, |τ| ≤ 30 N·m).
The action ``a ∈ [-1, 1]^18`` maps linearly onto each joint's range, so ``a = 0`` is the standing pose.
Simulation timestep 0.005 s; ``frame_skip`` physics steps per control step (default 1, so ``dt =
0.005`` s, 200 Hz control); episodes are truncated after ``max_episode_steps`` control steps (3000).

Observation (float32, 293 features; bodies are the 19 non-world bodies in model order: torso, then
leg0 coxa/femur/tibia, …, leg5 coxa/femur/tibia):

======================  ==========  =====================================================
slice                   size        content
======================  ==========  =====================================================
``[0]``                 1           torso height z (m)
``[1:5]``               4           torso orientation quaternion (w, x, y, z)
``[5:23]``              18          joint angles (rad), leg-major: hip yaw, hip pitch, knee
``[23:26]``             3           torso linear velocity (world frame, m/s)
``[26:29]``             3           torso angular velocity (local frame, rad/s)
``[29:47]``             18          joint velocities (rad/s)
``[47:161]``            19 × 6      body com-based velocities ``cvel`` (rot, lin)
``[161:179]``           18          actuator forces (N·m)
``[179:293]``           19 × 6      external contact forces ``cfrc_ext`` clipped to ``contact_force_range``
======================  ==========  =====================================================

Reward per step (each term in ``info["reward_terms"]``; they sum to the reward)::

    r = w_fwd · ẋ_torso + r_healthy − w_ctrl · ‖a‖² − w_contact · ‖clip(cfrc_ext)‖²

Termination: torso height outside ``healthy_z_range`` or torso flipped (its z-axis's world-z
component below ``min_upright``), or a non-finite state.
"""

from __future__ import annotations

from importlib import resources
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from envs.config import check_range, resolve_config
from envs.rendering import make_renderer

ENV_NAME = "Spider-v0"

DEFAULT_CONFIG: dict[str, Any] = {
    "forward_reward_weight": 1.0,
    "healthy_reward": 1.0,
    "ctrl_cost_weight": 0.05,
    "contact_cost_weight": 5e-4,
    "contact_force_range": (-1.0, 1.0),
    "healthy_z_range": (0.18, 1.0),
    "min_upright": 0.0,
    "reset_noise_scale": 0.1,
    "frame_skip": 1,
    "max_episode_steps": 3000,
    "render_width": 480,
    "render_height": 360,
}

OBS_SIZE = 293


def _model_path() -> str:
    return str(resources.files("envs") / "assets" / "spider.xml")


class SpiderEnv(gym.Env):
    """MuJoCo hexapod; see the module docstring for spaces, reward and termination."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, render_mode: str | None = None, **config: Any) -> None:
        cfg = resolve_config(ENV_NAME, DEFAULT_CONFIG, config)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"{ENV_NAME}: render_mode {render_mode!r}; allowed values: None, 'rgb_array'")
        check_range(ENV_NAME, "max_episode_steps", cfg["max_episode_steps"], 1, 10**7)
        if not isinstance(cfg["frame_skip"], int) or isinstance(cfg["frame_skip"], bool):
            raise ValueError(
                f"{ENV_NAME}: env_config 'frame_skip' = {cfg['frame_skip']!r}; allowed values: an int in [1, 100]"
            )
        check_range(ENV_NAME, "frame_skip", cfg["frame_skip"], 1, 100)
        check_range(ENV_NAME, "reset_noise_scale", cfg["reset_noise_scale"], 0.0, 1.0)
        z_range = cfg["healthy_z_range"]
        if not (
            isinstance(z_range, (list, tuple))
            and len(z_range) == 2
            and all(isinstance(z, (int, float)) and not isinstance(z, bool) for z in z_range)
            and 0.0 <= z_range[0] < z_range[1] <= 10.0
        ):
            raise ValueError(
                f"{ENV_NAME}: env_config 'healthy_z_range' = {z_range!r}; "
                "allowed values: [low, high] with 0 <= low < high <= 10"
            )
        self.cfg = cfg
        self.render_mode = render_mode

        self.model = mujoco.MjModel.from_xml_path(_model_path())
        self.data = mujoco.MjData(self.model)
        self.frame_skip = int(cfg["frame_skip"])
        self.dt = float(self.model.opt.timestep) * self.frame_skip
        self._torso = self.model.body("torso").id
        low, high = self.model.actuator_ctrlrange.T
        self._ctrl_mid = (low + high) / 2
        self._ctrl_half = (high - low) / 2
        self._init_qpos = self.model.qpos0.copy()
        self._init_qvel = np.zeros(self.model.nv)
        self._steps = 0
        self._renderer: mujoco.Renderer | None = None

        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.model.nu,), np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_SIZE,), np.float32)

    # --- gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        s = self.cfg["reset_noise_scale"]
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self._init_qpos + self.np_random.uniform(-s, s, self.model.nq)
        self.data.qpos[2] = self._init_qpos[2]  # start at the nominal height, above the floor
        self.data.qvel[:] = self._init_qvel + s * self.np_random.standard_normal(self.model.nv)
        self.data.ctrl[:] = self._ctrl_mid
        mujoco.mj_forward(self.model, self.data)
        self._steps = 0
        return self._obs(), {"x_position": float(self.data.qpos[0])}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        x_before = float(self.data.qpos[0])
        self.data.ctrl[:] = self._ctrl_mid + a * self._ctrl_half
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        mujoco.mj_rnePostConstraint(self.model, self.data)  # fills cfrc_ext
        self._steps += 1

        x_velocity = (float(self.data.qpos[0]) - x_before) / self.dt
        contact = self._contact_forces()
        healthy = self._is_healthy()
        cfg = self.cfg
        terms = {
            "forward": cfg["forward_reward_weight"] * x_velocity,
            "healthy": cfg["healthy_reward"] if healthy else 0.0,
            "ctrl": -cfg["ctrl_cost_weight"] * float(np.sum(a * a)),
            "contact": -cfg["contact_cost_weight"] * float(np.sum(contact * contact)),
        }
        reward = float(sum(terms.values()))
        terminated = not healthy
        truncated = self._steps >= cfg["max_episode_steps"] and not terminated
        info = {"reward_terms": terms, "x_position": float(self.data.qpos[0]), "x_velocity": x_velocity}
        return self._obs(contact), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = make_renderer(self.model, self.cfg["render_height"], self.cfg["render_width"])
        self._renderer.update_scene(self.data, camera="track")
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- helpers -------------------------------------------------------------------------------
    def _contact_forces(self) -> np.ndarray:
        low, high = self.cfg["contact_force_range"]
        return np.clip(self.data.cfrc_ext[1:], low, high)

    def _is_healthy(self) -> bool:
        z_low, z_high = self.cfg["healthy_z_range"]
        z = self.data.qpos[2]
        upright = self.data.xmat[self._torso][8]  # world-z component of the torso's z-axis
        finite = bool(np.isfinite(self.data.qpos).all() and np.isfinite(self.data.qvel).all())
        return finite and z_low <= z <= z_high and upright >= self.cfg["min_upright"]

    def _obs(self, contact: np.ndarray | None = None) -> np.ndarray:
        d = self.data
        if contact is None:
            contact = self._contact_forces()
        obs = np.concatenate((d.qpos[2:], d.qvel, d.cvel[1:].ravel(), d.actuator_force, contact.ravel()))
        return np.nan_to_num(obs, posinf=1e6, neginf=-1e6).astype(np.float32)
