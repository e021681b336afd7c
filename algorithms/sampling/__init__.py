"""Sampling: the env runner that moves all sub-envs as one batch, its connector pieces and the
batched observation filter (RLlib's ``SingleAgentEnvRunner`` and ``MeanStdFilter`` subclassed)."""
