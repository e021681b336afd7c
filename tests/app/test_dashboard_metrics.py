"""The Grafana dashboard shipped in app/ plots exactly the gauges Drover exports."""

from __future__ import annotations

import json
import math
import re
from importlib import resources

from app.dashboard_metrics import GAUGES, DashboardMetrics
from app.metrics import IterationMetrics


def test_grafana_dashboard_has_one_panel_per_gauge():
    dashboard = json.loads((resources.files("app") / "grafana_dashboard.json").read_text())
    exprs = [t["expr"] for p in dashboard["panels"] for t in p["targets"]]
    plotted = {m for e in exprs for m in re.findall(r"ray_(drover_\w+)\{", e)}
    assert plotted == set(GAUGES)
    assert all('experiment=~"$experiment"' in e for e in exprs)
    assert {v["name"] for v in dashboard["templating"]["list"]} == {"datasource", "experiment"}


def test_record_skips_unmeasured_values(ray_local):
    fields = {f: 1.0 for f in IterationMetrics.__dataclass_fields__}
    fields.update(iteration=1, env_steps=10, trained_steps=0, learner_updates=0, policy_lag_mean=math.nan)
    metrics = DashboardMetrics("unit", "CartPole-v1")
    metrics.record(IterationMetrics(**fields))  # NaN policy lag: left unset, no error
    assert set(metrics._gauges) == set(GAUGES)
    assert all(f in IterationMetrics.__dataclass_fields__ for f, _ in GAUGES.values())
