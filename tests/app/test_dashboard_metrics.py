"""The Grafana dashboard shipped in app/ plots exactly the gauges Drover exports."""

from __future__ import annotations

import json
import math
import re
from importlib import resources

from app.dashboard_metrics import GAUGES, TAG_KEYS, DashboardMetrics
from app.metrics import IterationMetrics


def test_grafana_dashboard_has_one_panel_per_gauge():
    dashboard = json.loads((resources.files("app") / "grafana_dashboard.json").read_text())
    exprs = [t["expr"] for p in dashboard["panels"] for t in p["targets"]]
    plotted = {m for e in exprs for m in re.findall(r"ray_(drover_\w+)\{", e)}
    assert plotted == set(GAUGES)
    assert all('experiment=~"$experiment"' in e for e in exprs)
    assert {v["name"] for v in dashboard["templating"]["list"]} == {"datasource", "experiment"}


class _RecordingGauge:
    """Stands in for ``ray.util.metrics.Gauge``: remembers how it was built and every ``set``."""

    def __init__(self, name, description="", tag_keys=()):
        self.name, self.description, self.tag_keys = name, description, tuple(tag_keys)
        self.calls: list[tuple[float, dict[str, str]]] = []

    def set(self, value, tags=None):
        self.calls.append((value, dict(tags or {})))


def test_record_skips_unmeasured_values(monkeypatch):
    import ray.util.metrics

    monkeypatch.setattr(ray.util.metrics, "Gauge", _RecordingGauge)  # no Ray needed
    # A distinct value per field, so that a gauge fed the wrong field is caught; NaN policy lag: unmeasured.
    fields = {f: 100.25 + i for i, f in enumerate(IterationMetrics.__dataclass_fields__)}
    fields.update(iteration=1, env_steps=10, trained_steps=0, learner_updates=0, policy_lag_mean=math.nan)
    metrics = DashboardMetrics("unit", "CartPole-v1")
    assert set(metrics._gauges) == set(GAUGES)
    gauges = {name: gauge for name, (_, gauge) in metrics._gauges.items()}
    for name, gauge in gauges.items():
        assert isinstance(gauge, _RecordingGauge)
        assert (gauge.name, gauge.description, gauge.tag_keys) == (name, GAUGES[name][1], TAG_KEYS)

    metrics.record(IterationMetrics(**fields))

    assert gauges["drover_policy_lag_mean"].calls == []  # NaN: left unset, no error
    tags = {"experiment": "unit", "env": "CartPole-v1"}
    for name, (field, _) in GAUGES.items():
        if field == "policy_lag_mean":
            continue
        assert gauges[name].calls == [(float(fields[field]), tags)], name
    assert gauges["drover_env_steps_total"].calls == [(10.0, tags)]
