"""drover average: the policy weights of checkpoints of one run, averaged (each critic head moved to the
mean PopArt statistics first), the rest the first checkpoint's; refusals in one line, nothing written."""

from __future__ import annotations

import json

import torch

from app.cli import main
from app.evaluate import evaluate
from app.experiment import EXPERIMENT_FILE
from app.policy.export import export_policy, load_checkpoint, observation_filter


def test_the_average_is_the_mean_of_the_weights_with_each_critics_values_kept(checkpoints, tmp_path, capsys):
    first, second = checkpoints["box"], checkpoints["box_next"]
    out = tmp_path / "mean"
    assert main(["average", "--checkpoint", str(first), str(second), "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    a, b, mean = (load_checkpoint(p) for p in (first, second, out))
    sa, sb, sm = (m.module.state_dict() for m in (a, b, mean))
    assert not torch.equal(sa["actor.0.weight"], sb["actor.0.weight"])  # the run moved between the two
    assert not torch.equal(sa["value_std"], sb["value_std"])  # and so did PopArt's statistics
    head = {
        n for n, p in a.module.named_parameters() if p is a.module.value_head.weight or p is a.module.value_head.bias
    }
    assert len(head) == 2
    for key in sa.keys() - head - {"value_mean", "value_std"}:
        torch.testing.assert_close(sm[key], (sa[key] + sb[key]) / 2)
    # the heads' unnormalised values, σ (W h + b) + μ, are averaged: on any last hidden layer h
    h = torch.randn(7, a.module.value_head.in_features, generator=torch.Generator().manual_seed(0))

    def values(m) -> torch.Tensor:
        with torch.no_grad():
            return m.module.value_std * m.module.value_head(h) + m.module.value_mean

    torch.testing.assert_close(values(mean), (values(a) + values(b)) / 2)
    # the observation filter is the first checkpoint's, and the result is a checkpoint like any other
    assert (observation_filter(mean.env_to_module).mean == observation_filter(a.env_to_module).mean).all()
    experiment = json.loads((out / EXPERIMENT_FILE).read_text())
    assert experiment["averaged_from"] == [str(first.resolve()), str(second.resolve())]
    spec = export_policy(out, "onnx", tmp_path / "mean.onnx", True, {})
    assert spec["averaged_from"] == experiment["averaged_from"]
    report = evaluate(out, episodes=2, deterministic=True)
    assert report["episodes"] == 2 and report["episode_return_mean"] < 0  # Pendulum's return
    assert "not written by drover" not in capsys.readouterr().err


def test_averaging_refuses_in_one_line_and_writes_nothing(checkpoints, tmp_path, capsys):
    box, cartpole = str(checkpoints["box"]), str(checkpoints["discrete"])
    out = tmp_path / "mean"
    exists = tmp_path / "exists"
    exists.mkdir()
    for argv, message in (
        (["--checkpoint", box, "--out", str(out)], "--checkpoint: 1 given; allowed values: two or more"),
        (["--checkpoint", box, cartpole, "--out", str(out)], "env = 'CartPole-v1', 'Pendulum-v1' in"),
        (["--checkpoint", box, str(tmp_path), "--out", str(out)], "not an RLlib checkpoint directory"),
        (["--checkpoint", box, box, "--out", str(exists)], "--out"),
    ):
        assert main(["average", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists() and not any(exists.iterdir())
