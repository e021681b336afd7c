"""drover export: the exported graph acts exactly as RLlib's module + connectors do (Box, Discrete, Dict
observations with images, Dict actions), runs with onnxruntime alone, and evaluates like a checkpoint."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import tree

from app.cli import main
from app.policy.export import export_policy, load_checkpoint, sidecar_path
from app.policy.onnx_policy import BadObservation, OnnxPolicy
from tests.app.policy.conftest import CASES, real_observations

N_OBS = 1000


def rllib_actions(checkpoint: Path, observations: list) -> list:
    """RLlib's deterministic env actions: the checkpoint's connectors (filter frozen) and RLModule."""
    import torch
    from ray.rllib.core.columns import Columns
    from ray.rllib.env.single_agent_episode import SingleAgentEpisode

    policy = load_checkpoint(checkpoint)
    for piece in policy.env_to_module.connectors:
        if hasattr(piece, "freeze_stats"):
            piece.freeze_stats()
    env = gym.make(policy.experiment["env"], **policy.experiment["env_config"])
    episodes = [
        SingleAgentEpisode(observations=[o], observation_space=env.observation_space, action_space=env.action_space)
        for o in observations
    ]
    env.close()
    batch = policy.env_to_module(episodes=episodes, rl_module=policy.module, explore=False, shared_data={})
    with torch.no_grad():
        out = policy.module.forward_inference(batch)
    out = policy.module_to_env(batch=out, episodes=episodes, rl_module=policy.module, explore=False, shared_data={})
    actions = out[Columns.ACTIONS_FOR_ENV]
    if isinstance(actions, (dict, tuple)):  # a struct of batched leaves → one struct per observation
        return [tree.map_structure(lambda leaf, i=i: leaf[i], actions) for i in range(len(observations))]
    return list(actions)


@pytest.mark.parametrize("case", list(CASES))
def test_exported_actions_equal_rllibs(checkpoints, tmp_path, case):
    env_name, env_config, _ = CASES[case]
    out = tmp_path / "policy.onnx"
    spec = export_policy(checkpoints[case], "onnx", out)
    assert spec["env"] == env_name and spec["deterministic"] and sidecar_path(out).exists()
    # No path of the exporting machine in the file (torch's exporter writes stack traces into node metadata).
    assert str(Path(__file__).resolve().parents[3]).encode() not in out.read_bytes()
    observations = real_observations(env_name, env_config, N_OBS)
    expected = rllib_actions(checkpoints[case], observations)
    got = OnnxPolicy(out).act(observations)
    assert len(got) == len(expected) == N_OBS
    continuous, discrete = [], []
    for a, b in zip(got, expected, strict=True):
        for x, y in zip(tree.flatten(a), tree.flatten(b), strict=True):
            x, y = np.asarray(x), np.asarray(y)
            (discrete if y.dtype.kind in "iu" else continuous).append((x, y))
    if continuous:
        assert max(float(np.abs(x - y).max()) for x, y in continuous) < 1e-5
    for x, y in discrete:
        assert np.array_equal(x, y)
    # Not a constant policy: the comparison saw different actions.
    assert len({np.asarray(tree.flatten(a)[0]).tobytes() for a in got}) > 1


def test_torchscript_export_matches_onnx(checkpoints, tmp_path):
    import torch

    observations = real_observations("Pendulum-v1", {}, 64)
    export_policy(checkpoints["box"], "onnx", tmp_path / "p.onnx")
    spec = export_policy(checkpoints["box"], "torchscript", tmp_path / "p.pt")
    assert spec["format"] == "torchscript"
    scripted = torch.jit.load(str(tmp_path / "p.pt"))
    with torch.no_grad():
        action = scripted(torch.as_tensor(np.stack(observations), dtype=torch.float32))[0].numpy()
    assert np.abs(action - np.stack(OnnxPolicy(tmp_path / "p.onnx").act(observations))).max() < 1e-5


def test_exported_file_runs_with_onnxruntime_alone(checkpoints, tmp_path):
    """No Ray, RLlib, torch or Drover module in a process that runs the exported file with its sidecar."""
    out = tmp_path / "policy.onnx"
    export_policy(checkpoints["dict"], "onnx", out)
    observations = real_observations(*CASES["dict"][:2], 5)
    np.savez(tmp_path / "obs.npz", **{k: np.stack([o[k] for o in observations]) for k in observations[0]})
    expected = OnnxPolicy(out).act(observations)
    code = f"""
import json, sys
import numpy as np, onnxruntime as ort
spec = json.load(open({str(sidecar_path(out))!r}))
obs = np.load({str(tmp_path / "obs.npz")!r})
feeds = {{i["name"]: obs[i["name"][len("obs."):]].astype(i["dtype"]) for i in spec["inputs"]}}
session = ort.InferenceSession({str(out)!r}, providers=["CPUExecutionProvider"])
names = [o["name"] for o in spec["outputs"]]
result = dict(zip(names, session.run(names, feeds)))
bad = sorted(m for m in sys.modules if m.split(".")[0] in ("ray", "torch", "app", "algorithms", "envs"))
print(json.dumps({{"bad": bad, "controls": result["action.controls"].tolist(),
                  "turn_signal": result["action.turn_signal"].tolist()}}))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["bad"] == []
    assert np.allclose(result["controls"], [a["controls"] for a in expected], atol=1e-6)
    assert result["turn_signal"] == [int(a["turn_signal"]) for a in expected]


def test_stochastic_export_samples_with_correct_log_probs(checkpoints, tmp_path):
    """With ``noise``, the Gaussian action is μ + σ ε and ``action_logp`` is its log-density."""
    from scipy.stats import norm

    out = tmp_path / "policy.onnx"
    spec = export_policy(checkpoints["box"], "onnx", out, deterministic=False)
    assert not spec["deterministic"] and spec["noise"] == [{"leaf": "action", "kind": "gaussian", "size": 1}]
    policy = OnnxPolicy(out)
    feeds = policy.batch_inputs(real_observations("Pendulum-v1", {}, 256))
    rng = np.random.default_rng(0)
    outputs = policy.run(feeds, rng)
    mean, log_std = np.split(outputs["action_dist_inputs"], 2, axis=1)
    a = outputs["module_action"]
    assert np.allclose(outputs["action_logp"], norm.logpdf(a, mean, np.exp(log_std)).sum(1), atol=1e-4)
    assert np.std(a - mean) > 0.5 * float(np.exp(log_std).mean())  # really sampled
    deterministic = policy.run(feeds, deterministic=True)
    assert np.allclose(deterministic["module_action"], mean, atol=1e-6)


def test_stochastic_multi_discrete_export_samples_each_component_with_its_log_prob(checkpoints, tmp_path):
    """Gumbel-max per component; ``action_logp`` = Σ_i log softmax(logits_i)[a_i], as TorchMultiCategorical."""
    out = tmp_path / "policy.onnx"
    spec = export_policy(checkpoints["multi_discrete"], "onnx", out, deterministic=False)
    assert spec["noise"] == [{"leaf": "action", "kind": "gumbel_uniform", "size": 12}]
    policy = OnnxPolicy(out)
    outputs = policy.run(policy.batch_inputs(real_observations("CopyDigits-v0", {}, 512)), np.random.default_rng(0))
    a, logits = outputs["module_action"], outputs["action_dist_inputs"].reshape(-1, 3, 4)
    assert a.shape == (512, 3) and a.dtype.kind in "iu"
    log_probs = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    expected = np.take_along_axis(log_probs, a[..., None], -1).squeeze(-1).sum(-1)
    assert np.allclose(outputs["action_logp"], expected, atol=1e-5)
    assert len({row.tobytes() for row in a}) > 4  # really sampled


def test_bad_observations_are_refused_by_field(checkpoints, tmp_path):
    out = tmp_path / "policy.onnx"
    export_policy(checkpoints["dict"], "onnx", out)
    policy = OnnxPolicy(out)
    good = real_observations(*CASES["dict"][:2], 1)[0]
    with pytest.raises(BadObservation, match="missing key 'lidar'"):
        policy.act([{k: v for k, v in good.items() if k != "lidar"}])
    with pytest.raises(BadObservation, match=r"obs.ego: shape \[2\] per observation"):
        policy.act([{**good, "ego": [1.0, 2.0]}])
    with pytest.raises(BadObservation, match="obs.lidar: non-finite"):
        policy.act([{**good, "lidar": np.full_like(good["lidar"], np.nan)}])


def test_export_ships_env_settings_that_leave_the_spaces_alone(checkpoints, tmp_path, capsys):
    """``--set env.KEY=VALUE``: settings the policy drives with (Driving-v0's emergency brake) go into the
    sidecar's env settings; one that changes the spaces, or another section, is refused in one line."""
    out, driving = tmp_path / "policy.onnx", str(checkpoints["dict"])
    assert main(["export", "--checkpoint", driving, "--set", "env.emergency_braking=0.7", "--out", str(out)]) == 0
    env_config = json.loads(sidecar_path(out).read_text())["env_config"]
    assert env_config["emergency_braking"] == 0.7 and env_config["camera"] is True
    assert main(["export", "--checkpoint", driving, "--set", "env.braking_demand=true", "--out", str(out)]) == 2
    assert "--set braking_demand: changes the env's spaces" in capsys.readouterr().err
    assert main(["export", "--checkpoint", driving, "--set", "model.actor_hiddens=[8]", "--out", str(out)]) == 2
    assert "does not apply to export" in capsys.readouterr().err
    assert "emergency_braking" in json.loads(sidecar_path(out).read_text())["env_config"]  # nothing overwritten


def test_evaluate_an_exported_policy(checkpoints, tmp_path):
    out = tmp_path / "policy.onnx"
    assert main(["export", "--checkpoint", str(checkpoints["discrete"]), "--out", str(out)]) == 0
    report_path = tmp_path / "evaluation.json"
    assert main(["evaluate", "--policy", str(out), "--episodes", "2", "--output", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    assert report["episodes"] == 2 and report["env"] == "CartPole-v1" and report["policy"] == str(out)
    assert report["episode_return_mean"] >= 8  # CartPole's shortest episodes


def test_a_model_directory_is_evaluated_through_its_exported_policy(checkpoints, tmp_path, monkeypatch):
    """``--checkpoint models/NAME``: a directory with policy.onnx and its sidecar (no pickles) is evaluated
    as ``--policy DIR/policy.onnx``; the default report goes under runs/, not into the model directory."""
    model = tmp_path / "models" / "cartpole"
    assert main(["export", "--checkpoint", str(checkpoints["discrete"]), "--out", str(model / "policy.onnx")]) == 0
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "--checkpoint", str(model), "--episodes", "2"]) == 0
    report = json.loads((tmp_path / "runs" / "evaluate-cartpole" / "evaluation.json").read_text())
    assert report["episodes"] == 2 and report["policy"] == str(model / "policy.onnx")
    assert sorted(p.name for p in model.iterdir()) == ["policy.onnx", "policy.onnx.json"]
    (model / "policy.onnx.json").unlink()  # without its sidecar it is neither kind: a one-line refusal
    assert main(["evaluate", "--checkpoint", str(model), "--episodes", "2"]) == 2
