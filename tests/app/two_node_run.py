"""Run by tests/app/test_placement.py in its own process: a 2-node Ray cluster on loopback
(``ray.cluster_utils.Cluster``), VTracePPO with ``--placement resources``, a JSON report on stdout."""

from __future__ import annotations

import json

import ray
from ray.cluster_utils import Cluster

from app.experiment import Experiment
from app.placement import RUNNER_RESOURCE


def main() -> None:
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 2, "include_dashboard": False})
    worker = cluster.add_node(num_cpus=2, resources={RUNNER_RESOURCE: 2})
    try:
        ray.init(address=cluster.address, log_to_driver=False)
        cluster.wait_for_nodes()
        experiment = Experiment(
            env="CartPole-v1",
            seed=0,
            num_env_runners=2,
            placement="resources",
            overrides={"model": {"actor_hiddens": [16], "critic_hiddens": [16]}},
        )
        algo = experiment.build_config().build_algo()
        try:
            # Until 2,000+ env steps and a learner update, or 60 iterations: a loaded machine can take
            # several (short) iterations before the worker node's runners return their first samples.
            results = []
            while len(results) < 60:
                results.append(algo.train())
                sampled = results[-1]["env_runners"].get("num_env_steps_sampled_lifetime", 0)
                updated = "learners" in results[-1]
                if len(results) >= 8 and sampled > 2000 and updated:
                    break
            runner_nodes = algo.env_runner_group.foreach_env_runner(
                lambda runner: ray.get_runtime_context().get_node_id(), local_env_runner=False
            )
        finally:
            algo.stop()
        report = {
            "head_node": cluster.head_node.node_id,
            "worker_node": worker.node_id,
            "driver_node": ray.get_runtime_context().get_node_id(),
            "runner_nodes": runner_nodes,
            "env_steps": [r["env_runners"].get("num_env_steps_sampled_lifetime", 0) for r in results],
            # An IMPALA iteration without a finished update reports no learner stats: the last one that has.
            "learner_updates": next(
                (r["learners"]["__all_modules__"]["num_learner_updates"] for r in reversed(results) if "learners" in r),
                0,
            ),
        }
        print("REPORT " + json.dumps(report), flush=True)
    finally:
        ray.shutdown()
        cluster.shutdown()


if __name__ == "__main__":
    main()
