"""Driving-v0 evaluation figures: safety, speed, rule-keeping and comfort, overall and by scenario kind.

Per episode (from the env's ``info`` dicts; the scenario from the reset ``info``):
- ``crashed``, ``hit`` (what was hit and where, as the env's ``info["hit"]``: ``car/front``,
  ``stalled car/side``, …), ``offroad`` (any step with a wheel off the road), ``distance_m``;
- ``speed_fraction``: the mean over steps of speed ÷ the scenario's speed limit;
- ``lane_changes``, ``unsignalled_lane_changes`` (counted by the env only with ``discrete_controls``, whose
  action has a turn signal) and ``speeding_onsets`` (steps where the ego starts exceeding the limit);
- ``jerk_rms``: √(mean over steps of ȧ²), ȧ the change of the commanded acceleration per second (m/s³);
- ``emergency_brakings``: steps where the env's emergency brake (``emergency_braking``) starts to act;
  ``side_guard_steers`` the same for its side guard (``side_guard``).

Aggregates: rates over episodes (collision, off-road), counts per km and per 100 km over the distance
driven, means over episodes, ``collisions_by_hit`` (count per ``hit``); ``by_scenario`` the same for each
kind of :data:`SCENARIO_KINDS`.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

# kind -> predicate on the scenario drawn at reset (``DrivingEnv.scenario``)
SCENARIO_KINDS: dict[str, Any] = {
    "stalled cars": lambda s: s["stalled_vehicles"] > 0,
    "pedestrians": lambda s: s["pedestrians"] > 0,
    "low friction (< 0.7)": lambda s: s["friction"] < 0.7,
    "dense traffic (density ≥ 1)": lambda s: s["traffic_density"] >= 1.0,
}
CLEAR = "none of these"

# (report key, markdown column, format)
TABLE_COLUMNS = (
    ("episodes", "episodes", "{:d}"),
    ("collision_rate", "collisions", "{:.1%}"),
    ("collisions_per_100km", "per 100 km", "{:.1f}"),
    ("speed_fraction_mean", "speed ÷ limit", "{:.2f}"),
    ("offroad_rate", "off-road", "{:.1%}"),
    ("lane_changes_per_km", "lane changes / km", "{:.2f}"),
    ("unsignalled_lane_changes_per_km", "unsignalled / km", "{:.2f}"),
    ("speeding_onsets_per_km", "speeding onsets / km", "{:.2f}"),
    ("jerk_rms_mean", "jerk RMS (m/s³)", "{:.1f}"),
    ("emergency_brakings_per_km", "emergency brakings / km", "{:.2f}"),
    ("side_guard_steers_per_km", "side-guard steers / km", "{:.2f}"),
)


class DrivingEpisode:
    """Accumulates one Driving-v0 episode's figures."""

    def __init__(self, scenario: dict[str, Any]) -> None:
        self.scenario = scenario
        self.steps = 0
        self.speed_sum = self.fraction_sum = self.jerk_sq_sum = 0.0
        self.unsignalled = self.speeding_onsets = self.lane_changes = self.emergency_brakings = 0
        self.side_guard_steers = 0
        self.lane: int | None = None
        self.was_speeding = self.was_braking = self.was_guarding = self.crashed = self.offroad = False
        self.distance = 0.0
        self.hit: str | None = None

    def step(self, info: dict[str, Any]) -> None:
        self.steps += 1
        speed = float(info["speed"])
        self.speed_sum += speed
        self.fraction_sum += speed / float(info.get("speed_limit", math.inf))
        self.jerk_sq_sum += float(info.get("jerk", 0.0)) ** 2
        speeding = bool(info.get("speeding", False))
        self.speeding_onsets += int(speeding and not self.was_speeding)
        self.was_speeding = speeding
        braking = bool(info.get("emergency_braking", False))
        self.emergency_brakings += int(braking and not self.was_braking)
        self.was_braking = braking
        guarding = bool(info.get("side_guard", False))
        self.side_guard_steers += int(guarding and not self.was_guarding)
        self.was_guarding = guarding
        self.unsignalled += int(bool(info.get("unsignalled_lane_change", False)))
        lane = info.get("lane")
        self.lane_changes += int(self.lane is not None and lane != self.lane)
        self.lane = lane
        self.crashed |= bool(info.get("crashed", False))
        self.hit = info.get("hit") or self.hit
        self.offroad |= bool(info.get("offroad", False))
        self.distance = float(info.get("distance", self.distance))

    def summary(self) -> dict[str, Any]:
        n = max(self.steps, 1)
        kinds = [kind for kind, test in SCENARIO_KINDS.items() if self.scenario and test(self.scenario)]
        return {
            "crashed": self.crashed,
            "hit": self.hit,
            "offroad": self.offroad,
            "distance_m": self.distance,
            "mean_speed": self.speed_sum / n,
            "speed_fraction": self.fraction_sum / n,
            "lane_changes": self.lane_changes,
            "unsignalled_lane_changes": self.unsignalled,
            "speeding_onsets": self.speeding_onsets,
            "violations": self.unsignalled + self.speeding_onsets,
            "jerk_rms": math.sqrt(self.jerk_sq_sum / n),
            "emergency_brakings": self.emergency_brakings,
            "side_guard_steers": self.side_guard_steers,
            "scenario_kinds": kinds or [CLEAR],
        }


def _per_km(count: float, km: float) -> float:
    return count / km if km > 0 else math.nan


def figures(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """The aggregate figures of Driving-v0 ``episodes`` (their summaries)."""
    if not episodes:
        return {"episodes": 0}
    km = sum(e["distance_m"] for e in episodes) / 1000.0
    crashes = sum(e["crashed"] for e in episodes)
    return {
        "episodes": len(episodes),
        "km": km,
        "collision_rate": crashes / len(episodes),
        "collisions_per_100km": _per_km(100.0 * crashes, km),
        "offroad_rate": float(np.mean([e["offroad"] for e in episodes])),
        "mean_speed": float(np.mean([e["mean_speed"] for e in episodes])),
        "speed_fraction_mean": float(np.mean([e["speed_fraction"] for e in episodes])),
        "lane_changes_per_km": _per_km(sum(e.get("lane_changes", 0) for e in episodes), km),
        "unsignalled_lane_changes_per_km": _per_km(sum(e["unsignalled_lane_changes"] for e in episodes), km),
        "speeding_onsets_per_km": _per_km(sum(e["speeding_onsets"] for e in episodes), km),
        "violations_per_km": _per_km(sum(e["violations"] for e in episodes), km),
        "jerk_rms_mean": float(np.mean([e["jerk_rms"] for e in episodes])),
        "emergency_brakings_per_km": _per_km(sum(e.get("emergency_brakings", 0) for e in episodes), km),
        "side_guard_steers_per_km": _per_km(sum(e.get("side_guard_steers", 0) for e in episodes), km),
        "collisions_by_hit": dict(Counter(e["hit"] for e in episodes if e["crashed"] and e.get("hit")).most_common()),
    }


def aggregate(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """:func:`figures` over all ``episodes``, plus ``by_scenario``: the same per scenario kind."""
    out = figures(episodes)
    out["by_scenario"] = {
        kind: figures([e for e in episodes if kind in e["scenario_kinds"]]) for kind in (*SCENARIO_KINDS, CLEAR)
    }
    return out


def markdown_table(reports: dict[str, dict[str, Any]]) -> str:
    """One row per (driver, scenario kind): ``reports`` maps a driver's name to its evaluation report."""
    head = ["driver", "scenarios", *(title for _, title, _ in TABLE_COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, report in reports.items():
        groups = {"all": report, **report.get("by_scenario", {})}
        for kind, group in groups.items():
            if not group.get("episodes"):
                continue
            cells = [_cell(group.get(key), fmt) for key, _, fmt in TABLE_COLUMNS]
            lines.append("| " + " | ".join([name, kind, *cells]) + " |")
    return "\n".join(lines) + "\n"


def _cell(value: Any, fmt: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return fmt.format(value)
