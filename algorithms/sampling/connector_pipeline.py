"""``EnvToModulePipeline`` whose ``merge_states`` pairs each state with its connector by name.

RLlib 2.61's ``ConnectorPipelineV2.merge_states`` pairs the ``i``-th entry of the state dict with the
``i``-th connector of the pipeline. The state dict holds only the stateful connectors, so any stateless
piece in front of a stateful one shifts the pairing: with ``[FlattenObservations, MeanStdFilter, ...]``
(every Dict or image observation) the filter's states went to ``FlattenObservations``, the driver's
filter never took in the runners' statistics, and every checkpoint, export and evaluation normalised
with empty statistics while the runners trained with their own.
"""

from __future__ import annotations

from typing import Any

from ray.rllib.connectors.env_to_module import EnvToModulePipeline
from ray.rllib.utils.annotations import override


class NamedMergeEnvToModulePipeline(EnvToModulePipeline):
    @override(EnvToModulePipeline)
    def merge_states(self, states: list[dict[str, Any]]) -> dict[str, Any]:
        merged: dict[str, Any] = {}
        for connector in self.connectors:
            name = type(connector).__name__  # the key ConnectorPipelineV2.get_state gives it
            parts = [state[name] for state in states if name in state]
            if parts:
                merged[name] = connector.merge_states(parts)
        return merged
