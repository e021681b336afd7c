"""Regenerate the generated regions of ``docs/*.md`` and ``README.md`` from their sources (not a benchmark).

    python bench/report.py           # rewrite every generated region in place
    python bench/report.py --check   # exit 1 naming each stale region (nothing is written)

A generated region lies between two marker lines, ``<!-- NAME:start -->`` and ``<!-- NAME:end -->``;
``REGIONS`` says which file holds each region and what fills it: the settings table from
``algorithms/vtrace_ppo/settings.py``, the other tables from ``bench/results/*.json`` (written by the
other bench scripts). Only the standard library and ``algorithms.vtrace_ppo.settings`` (itself stdlib only;
``algorithms`` and ``algorithms.vtrace_ppo`` import RLlib lazily) are imported: no Ray, no torch.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run as a script: `algorithms` from this checkout

from algorithms.vtrace_ppo import settings  # noqa: E402  (stdlib only: the packages import RLlib lazily)

DOCS = ROOT / "docs"
README = "README.md"
RESULTS = ROOT / "bench" / "results"

MARKER = re.compile(r"^<!-- (?P<name>[a-z0-9-]+):(?P<edge>start|end) -->$", re.MULTILINE)


def _results(name: str) -> dict[str, Any]:
    return json.loads((RESULTS / name).read_text())


def _int(x: float | None) -> str:
    return "–" if x is None else f"{x:,.0f}"


# --- the generators -------------------------------------------------------------------------------
def settings_table() -> str:
    return settings.markdown_table()


def env_speed_table() -> str:
    data = _results("env_speed.json")
    lines = ["| env | config | steps/s |", "| --- | --- | ---: |"]
    for r in data["results"]:
        config = ", ".join(f"{k}={v}" for k, v in r["config"].items()) or "default"
        lines.append(f"| {r['env']} | {config} | {_int(r['steps_per_s'])} |")
    machine = data["machine"]
    lines += [
        "",
        f"`bench/results/env_speed.json`: {data['seconds_per_env']:g} s per env, one core pinned, random actions; "
        f"{machine['cpus']} CPUs, Python {machine['python']}, NumPy {machine['numpy']}.",
    ]
    return "\n".join(lines)


def throughput_rows(results: list[dict[str, Any]]) -> list[str]:
    """The throughput table's lines (``bench/throughput.py`` prints the same)."""
    ceilings = {r["env"]: r["env_steps_per_s"] for r in results if r["system"] == "ceiling"}
    appo = {r["env"]: r["env_steps_per_s"] for r in results if r["system"] == "rllib-appo"}
    lines = [
        "| env | system | env steps/s | trained steps/s | policy lag | × APPO | % of ceiling |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        vs_appo = f"{r['env_steps_per_s'] / appo[r['env']]:.2f}" if appo.get(r["env"]) else "–"
        vs_ceiling = f"{100 * r['env_steps_per_s'] / ceilings[r['env']]:.0f} %" if ceilings.get(r["env"]) else "–"
        trained = "–" if r["trained_steps_per_s"] is None else f"{r['trained_steps_per_s']:,.0f}"
        lag = "–" if r["policy_lag_mean"] is None else f"{r['policy_lag_mean']:.2f}"
        lines.append(
            f"| {r['env']} | {r['system']} | {r['env_steps_per_s']:,.0f} | {trained} | {lag} | {vs_appo} | "
            f"{vs_ceiling} |"
        )
    return lines


def throughput_table() -> str:
    """The table ``bench/throughput.py`` prints, from ``throughput.json``, and the run's conditions."""
    data = _results("throughput.json")
    results = data["results"]
    lines = throughput_rows(results)
    drover = {r["env"]: r["env_steps_per_s"] for r in results if r["system"] == "drover"}
    redis = [
        f"{r['env']} {100 * (r['env_steps_per_s'] / drover[r['env']] - 1):+.1f} %"
        for r in results
        if r["system"] == "drover-redis" and drover.get(r["env"])
    ]
    m = data["machine"]
    runs = f"{m['repeats']} runs per system, taking turns, the median run shown" if m["repeats"] > 1 else "one run"
    lines += [
        "",
        f"`bench/results/throughput.json`: {m['window_s']:g} s windows after {m['warmup_s']:g} s of warm-up, "
        f"{runs}; {m['num_env_runners']} env runner{'s' * (m['num_env_runners'] != 1)}, the presets' envs per "
        f"runner; {m['cpus']} CPUs, Python {m['python']}, Ray {m['ray']}.",
    ]
    if redis:
        lines += ["", f"Env steps/s of drover-redis against drover: {', '.join(redis)}."]
    return "\n".join(lines)


def learning_table() -> str:
    data = _results("learning.json")
    lines = [
        "| env | threshold | system | seed | steps to threshold | s to threshold | best return | final return "
        "| final, last 100 episodes | final policy, deterministic | env steps run | wall s |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in sorted(data["results"], key=lambda r: (_task(r["env"]), r["system"] != "VTracePPO", r["seed"])):
        reached = r["steps_to_threshold"] is not None
        steps = _int(r["steps_to_threshold"]) if reached else "not reached"
        seconds = f"{r['wall_s_to_threshold']:.0f}" if reached else "–"
        run = _int(r["curve"][-1][0]) if r["curve"] else "–"
        lines.append(
            f"| {r['env']} | {_int(r['threshold'])} | {r['system']} | {r['seed']} | {steps} | {seconds} | "
            f"{_int(r['best_return'])} | {_int(r['final_return'])} | {_int(r.get('final_return_last_100'))} | "
            f"{_eval(r)} | {run} | {r['wall_s']:.0f} |"
        )
    m = data["machine"]
    lines += ["", f"`bench/results/learning.json`: {m['cpus']} CPUs, Python {m['python']}."]
    return "\n".join(lines)


def _eval(row: dict[str, Any]) -> str:
    """The final policy's deterministic return over its evaluation episodes, or – where not measured."""
    if row.get("eval_return") is None:
        return "–"
    return f"{_int(row['eval_return'])} ({row['eval_episodes']} ep.)"


# Published figures at 1M env steps (mean ± std over seeds) to read beside ours; Sample Factory has rows of its own.
PUBLISHED = {
    "Hopper-v5": "CleanRL PPO (v4): 2,383 ± 272",
    "Ant-v5": "SB3 rl-zoo tuned PPO (v4): 1,327 ± 452",
}


def _seeds(n: int) -> str:
    return f"{n} seed{'s' * (n != 1)}"


def _task(env: str) -> str:
    """The env id without its version: Sample Factory's v4 rows sort beside the v5 ones."""
    return env.rsplit("-v", 1)[0]


def mean_std(xs: list[float]) -> str:
    """``mean ± sample std`` (the mean alone for one value)."""
    m = sum(xs) / len(xs)
    if len(xs) == 1:
        return f"{m:,.0f}"
    sd = (sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) ** 0.5
    return f"{m:,.0f} ± {sd:,.0f}"


# README's learning table: the tasks, Drover's env id for each, and the goal at 1M env steps.
README_TASKS = (
    ("Hopper", "Hopper-v5", 2000),
    ("Ant", "Ant-v5", 2000),
    ("Walker2d", "Walker2d-v5", None),
    ("HalfCheetah", "HalfCheetah-v5", None),
    ("CartPole", "CartPole-v1", None),
)


def readme_learning_table() -> str:
    """README's learning table: per task, each system's final return (the mean of its last 100 episodes
    where measured, else its last iteration's), mean ± std over its seeds, beside published figures."""
    rows = _results("learning.json")["results"]

    def cell(task: str, env: str, system: str) -> str:
        runs = [r for r in rows if _task(r["env"]) == task and r["system"] == system]
        smoothed = [r["final_return_last_100"] for r in runs if r.get("final_return_last_100") is not None]
        finals = smoothed or [r["final_return"] for r in runs if r["final_return"] is not None]
        if not finals:
            return "–"
        how = "" if smoothed else ", last iteration"
        other = sorted({r["env"] for r in runs} - {env})
        where = f"{', '.join(other)}, " if other else ""
        return f"{mean_std(finals)} ({where}{_seeds(len(finals))}{how})"

    lines = [
        "| task, 1M env steps (CartPole 300k) | goal | Drover VTracePPO | stock RLlib APPO | Sample Factory 2.1.1 | "
        "published |",
        "| --- | ---: | ---: | ---: | ---: | --- |",
    ]
    for task, env, goal in README_TASKS:
        lines.append(
            f"| {env} | {_int(goal)} | {cell(task, env, 'VTracePPO')} | {cell(task, env, 'APPO')} | "
            f"{cell(task, env, 'SampleFactory')} | {PUBLISHED.get(env, '–')} |"
        )
    return "\n".join(lines)


def learning_summary_table() -> str:
    """Per env and system over the seeds run: the mean ± std of the final and the best return, mean wall s."""
    data = _results("learning.json")
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in data["results"]:
        groups.setdefault((r["env"], r["system"]), []).append(r)

    lines = [
        "| env | system | seeds | final return | final, last 100 episodes | final policy, deterministic | best return "
        "| wall s | published |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for (env, system), rows in sorted(groups.items(), key=lambda kv: (_task(kv[0][0]), kv[0][1] != "VTracePPO")):
        finals = [r["final_return"] for r in rows if r["final_return"] is not None]
        bests = [r["best_return"] for r in rows if r["best_return"] is not None]
        if not finals:
            continue
        evals = [r["eval_return"] for r in rows if r.get("eval_return") is not None]
        last_100 = [r["final_return_last_100"] for r in rows if r.get("final_return_last_100") is not None]
        wall = sum(r["wall_s"] for r in rows) / len(rows)
        deterministic = f"{mean_std(evals)} ({_seeds(len(evals))})" if evals else "–"
        smoothed = f"{mean_std(last_100)} ({_seeds(len(last_100))})" if last_100 else "–"
        lines.append(
            f"| {env} | {system} | {len(rows)} | {mean_std(finals)} | {smoothed} | {deterministic} | "
            f"{mean_std(bests)} | {wall:,.0f} | {PUBLISHED.get(env, '')} |"
        )
    return "\n".join(lines)


def spider_speed_table() -> str:
    data = _results("spider_speed.json")
    lines = ["| checkpoint | env steps | forward speed (m/s) | falls | return |", "| --- | ---: | ---: | ---: | ---: |"]
    for r in data["checkpoints"]:
        speed = round(r["forward_speed_mean"], 2) + 0.0  # no "-0.00"
        lines.append(
            f"| {r['checkpoint']} | {_int(r['env_steps'])} | {speed:.2f} | {r['falls']} | "
            f"{_int(r['episode_return_mean'])} |"
        )
    first = data["first_checkpoint_at_1_m_per_s"]
    lines += [
        "",
        f"`bench/results/spider_speed.json`: run `{data['run']}`, {data['episodes_per_checkpoint']} deterministic "
        f"episodes per checkpoint; first checkpoint at ≥ 1 m/s without a fall: {_int(first)} env steps.",
    ]
    return "\n".join(lines)


def serve_latency_rows(rows: list[dict[str, Any]]) -> list[str]:
    """The serving table's lines (``bench/serve_latency.py`` prints the same)."""
    lines = [
        "| env | path | clients | p50 ms | p99 ms | actions/s | CPU cores: clients / server (busiest process) |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        cpu = (
            f"{r['client_cpu_cores']:.2f} / {r['server_cpu_cores']:.2f} "
            f"({r['busiest_server_process']} {r['busiest_server_process_cores']:.2f})"
            if "client_cpu_cores" in r
            else ""
        )
        lines.append(
            f"| {r['env']} | {r['path']} | {r['clients']} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | "
            f"{r['actions_per_s']:,.0f} | {cpu} |"
        )
    return lines


def serve_latency_table() -> str:
    data = _results("serve_latency.json")
    lines = serve_latency_rows(data["results"])
    gains = ", ".join(
        f"{env} {g['batching_gain_64_vs_1']:.1f}× at 64 clients over 1, p99 {g['p99_ms_1_client']:.1f} ms at 1 client"
        for env, g in data["goals"].items()
    )
    machine = data["machine"]
    weights = "trained checkpoints" if machine["trained_checkpoints"] else "the presets' networks, fresh weights"
    lines += [
        "",
        f"`bench/results/serve_latency.json`: {machine['seconds']:.0f} s per row, {weights}, "
        f"{machine['cpus']} CPUs. Serve: {gains}.",
    ]
    return "\n".join(lines)


def drills_table() -> str:
    data = _results("drills.json")
    lines = [
        "| drill | what happened | env steps | return (final / best) | exit | wall s |",
        "|---|---|---:|---:|---:|---:|",
    ]
    k = data.get("kills")
    if k:
        lines.append(
            f"| runner kill -9 | {k['kills']} kills every {k['every_s']:.0f} s, {k['restarts_counted']} restarts "
            f"counted | {k['final_env_steps']:,} | {k['final_episode_return_mean']:.0f} / "
            f"{k['best_episode_return_mean']:.0f} | {k['exit_code']} | {k['wall_s']:.0f} |"
        )
    r = data.get("redis")
    if r:
        during = r["env_steps_at_end_of_outage"] - r["env_steps_before"]
        lines.append(
            f"| redis-server stopped | {r['outage_s']:.0f} s outage: {during:,} env steps through Ray meanwhile; "
            f"Redis carried traffic again {r['redis_busy_again_after_s']} s after restart | {r['final_env_steps']:,} "
            f"| {r['final_episode_return_mean']:.0f} / – | {r['exit_code']} | {r['wall_s']:.0f} |"
        )
    lines += [
        "",
        f"`bench/results/drills.json` (`python bench/drills.py`), {data['machine']['cpus']} CPUs, CartPole-v1.",
    ]
    return "\n".join(lines)


def driving_table() -> str:
    data = _results("driving_table.json")
    lines = [data["table"].rstrip("\n"), ""]  # app.driving_figures.markdown_table, written by the bench
    config = ", ".join(f"{k}={v}" for k, v in data["env_config"].items()) or "Driving-v0's defaults"
    walls = ", ".join(f"{name} {s:.0f} s" for name, s in data["wall_s"].items())
    lines.append(
        f"`bench/results/driving_table.json`: {data['episodes']} episodes per driver from seed "
        f"{data['first_seed']:,}; env settings: {config}; evaluation wall time: {walls}."
    )
    for name, run in data.get("training", {}).items():
        if run.get("averaged_checkpoints"):  # drover average: the figures are those of its latest checkpoint
            lines.append(
                f"{name} is the mean of the weights of {run['averaged_checkpoints']} checkpoints of one `drover "
                f"train` run (`drover average`), the latest at {_int(run['env_steps'])} env steps and "
                f"{_int(run['wall_s'])} s (training return {run['episode_return_mean']:.0f} there)."
            )
            continue
        lines.append(
            f"{name} was trained for {_int(run['env_steps'])} env steps in {_int(run['wall_s'])} s "
            f"(`drover train`, training return {run['episode_return_mean']:.0f} at the end)."
        )
    return "\n".join(lines)


def driving_summary_table() -> str:
    """README's Driving-v0 table: per scenario kind, each driver's collisions, speed ÷ limit and
    violations (unsignalled lane changes + speeding onsets) per km, from ``driving_table.json``."""
    data = _results("driving_table.json")
    drivers = list(data["reports"])
    kinds = ["all", *data["reports"][drivers[0]]["by_scenario"]]
    head = " | ".join(drivers)
    lines = [
        "Each cell: collisions (share of episodes) / mean speed ÷ the limit / violations per km (unsignalled lane "
        "changes + speeding onsets).",
        "",
        f"| scenarios (episodes) | {head} |",
        "|---" * (len(drivers) + 1) + "|",
    ]
    for kind in kinds:
        cells = []
        for name in drivers:
            report = data["reports"][name]
            f = report if kind == "all" else report["by_scenario"][kind]
            cells.append(
                f"{100 * f['collision_rate']:.1f} % / {f['speed_fraction_mean']:.2f} / {f['violations_per_km']:.2f}"
            )
        episodes = (
            data["reports"][drivers[0]]["episodes"]
            if kind == "all"
            else data["reports"][drivers[0]]["by_scenario"][kind]["episodes"]
        )
        lines.append(f"| {kind} ({episodes}) | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"{data['episodes']} held-out episodes per driver (seeds from {data['first_seed']:,}), the same scenarios "
        "for every driver; `python bench/driving_table.py` wrote `bench/results/driving_table.json`.",
    ]
    return "\n".join(lines)


def driving_tradeoff_table() -> str:
    data = _results("driving_tradeoff.json")
    lines = [
        "| reward weighting | changed weights | env steps | collisions | per 100 km | speed ÷ limit | off-road "
        "| jerk RMS |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for row in data["rows"]:
        if "figures" not in row:
            lines.append(f"| {row['weighting']} | – | – | {row['error']} | | | | |")
            continue
        f, changed = row["figures"], ", ".join(f"{k} {v:g}" for k, v in row["reward_weights"].items()) or "none"
        lines.append(
            f"| {row['weighting']} | {changed} | {_int(row['env_steps'])} | {100 * f['collision_rate']:.1f} % | "
            f"{f['collisions_per_100km']:.1f} | {f['speed_fraction_mean']:.2f} | {100 * f['offroad_rate']:.1f} % | "
            f"{f['jerk_rms_mean']:.1f} |"
        )
    idm, m = data["idm_mobil"], data["machine"]
    lines += [
        f"| IDM/MOBIL (reference) | – | – | {100 * idm['collision_rate']:.1f} % | {idm['collisions_per_100km']:.1f} | "
        f"{idm['speed_fraction_mean']:.2f} | {100 * idm['offroad_rate']:.1f} % | {idm['jerk_rms_mean']:.1f} |",
        "",
        f"`bench/results/driving_tradeoff.json` (`python bench/driving_tradeoff.py`, plot `driving_tradeoff.png`): "
        f"{_int(m['stop_timesteps'])} env steps per weighting (training seed {m['training_seed']}, "
        f"{_int(m['train_s_all_weightings'])} s for all of them), {m['episodes']} evaluation episodes each from "
        f"seed {m['evaluation_seeds_from']:,}, deterministic policies.",
    ]
    return "\n".join(lines)


def soak_table() -> str:
    data = _results("soak.json")
    lines = [
        "| process | RSS after warm-up (MB) | RSS at the end (MB) | growth |",
        "| --- | ---: | ---: | ---: |",
    ]
    for kind, g in sorted(data["rss_growth"].items()):
        if g is not None:
            lines.append(f"| {kind} | {g['after_warm_up_mb']:.0f} | {g['end_mb']:.0f} | {100 * g['growth']:+.1f} % |")
    kills = data["kills"]
    lines += [
        "",
        f"`bench/results/soak.json` (`python bench/soak.py`, plot `soak.png`): {data['minutes']:g} minutes of "
        f"`drover train` on a flaky CartPole (`step()` raises with p = {data['raise_p']:g}, a NaN observation "
        f"entry with p = {data['nan_p']:g}), the env runner killed every {data['kill_every_s']:g} s: "
        f"{len(kills)} kills, {data['env_runner_restarts']} restarts counted, {_int(data['env_steps'])} env "
        f"steps, {_int(data['env_step_failures'])} env-step failures (sub-env restarted), "
        f"{_int(data['non_finite_env_steps'])} non-finite steps repaired, {data['skipped_updates']} updates "
        f"skipped; return {data['final_episode_return_mean']:.0f} at the end (best "
        f"{data['best_episode_return_mean']:.0f}); exit code {data['exit_code']}. Growth: the mean RSS over "
        "the last tenth of the run against the tenth after warm-up (the first fifth); a kind's RSS sums "
        "its processes.",
    ]
    return "\n".join(lines)


# (file under docs/, or README.md beside docs/, region name) → the generator of its content.
REGIONS: dict[tuple[str, str], Callable[[], str]] = {
    ("algorithm.md", "settings-table"): settings_table,
    ("environments.md", "env-speed"): env_speed_table,
    ("benchmarks.md", "throughput"): throughput_table,
    ("benchmarks.md", "learning"): learning_table,
    ("benchmarks.md", "learning-summary"): learning_summary_table,
    ("benchmarks.md", "spider-speed"): spider_speed_table,
    ("benchmarks.md", "serve-latency"): serve_latency_table,
    ("benchmarks.md", "driving-table"): driving_table,
    ("benchmarks.md", "driving-tradeoff"): driving_tradeoff_table,
    ("benchmarks.md", "drills"): drills_table,
    ("benchmarks.md", "soak"): soak_table,
    (README, "driving-summary"): driving_summary_table,
    (README, "learning-summary"): readme_learning_table,
}


def region_file(docs: Path, file: str) -> Path:
    """Where the regions of ``file`` live: README.md beside the docs folder, the rest in it."""
    return docs.parent / file if file == README else docs / file


# --- regions in files -----------------------------------------------------------------------------
def _spans(text: str) -> tuple[dict[str, tuple[int, int]], list[str]]:
    """``{name: (start, end)}`` of each region's content (between its marker lines) and the problems."""
    spans: dict[str, tuple[int, int]] = {}
    problems: list[str] = []
    open_name, open_at = None, 0
    for m in MARKER.finditer(text):
        name, edge = m["name"], m["edge"]
        if edge == "start":
            if open_name is not None:
                problems.append(f"region {open_name!r} has no end marker before {name!r} starts")
            open_name, open_at = name, m.end() + 1
        elif name != open_name:
            problems.append(f"end marker of region {name!r} without its start marker")
        else:
            if name in spans:
                problems.append(f"region {name!r} appears twice")
            spans[name] = (open_at, m.start())
            open_name = None
    if open_name is not None:
        problems.append(f"region {open_name!r} has no end marker")
    return spans, problems


def _body(generate: Callable[[], str]) -> str:
    return "\n" + generate().strip("\n") + "\n\n"


def render(docs: Path = DOCS) -> tuple[dict[Path, str], list[str]]:
    """Every docs file that holds a region with its regions regenerated, and the problems found (a region
    missing, an unknown one, unbalanced markers)."""
    problems: list[str] = []
    rendered: dict[Path, str] = {}
    files = sorted({f for f, _ in REGIONS} | {p.name for p in docs.glob("*.md")})
    for file in files:
        path = region_file(docs, file)
        expected = [name for f, name in REGIONS if f == file]
        if not path.exists():
            problems.append(f"{path.relative_to(docs.parent)}: missing (regions {', '.join(expected)})")
            continue
        text = path.read_text()
        spans, errors = _spans(text)
        where = path.relative_to(docs.parent)
        problems += [f"{where}: {e}" for e in errors]
        problems += [f"{where}: region {n!r} is missing" for n in expected if n not in spans]
        problems += [f"{where}: unknown region {n!r}" for n in spans if (file, n) not in REGIONS]
        new = text
        for name, (start, end) in sorted(spans.items(), key=lambda kv: -kv[1][0]):
            if (file, name) in REGIONS:
                new = new[:start] + _body(REGIONS[file, name]) + new[end:]
        rendered[path] = new
    return rendered, problems


def check(docs: Path = DOCS) -> list[str]:
    """One line per stale region (``docs/FILE.md: region 'NAME' is out of date``) or marker problem."""
    rendered, problems = render(docs)
    for path, new in rendered.items():
        old = path.read_text()
        if new == old:
            continue
        old_spans, _ = _spans(old)
        new_spans, _ = _spans(new)
        for name in sorted(old_spans):
            if name in new_spans and old[slice(*old_spans[name])] != new[slice(*new_spans[name])]:
                problems.append(
                    f"{path.relative_to(docs.parent)}: region {name!r} is out of date (python bench/report.py)"
                )
    return problems


def regenerate(docs: Path = DOCS) -> list[Path]:
    """Rewrite the files whose regions changed; returns them. Raises on marker problems."""
    rendered, problems = render(docs)
    if problems:
        raise SystemExit("\n".join(problems))
    changed = [path for path, new in rendered.items() if path.read_text() != new]
    for path in changed:
        path.write_text(rendered[path])
    return changed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="exit 1 if a generated region is out of date")
    parser.add_argument("--docs", type=Path, default=DOCS, help="the docs folder (default: docs/)")
    args = parser.parse_args(argv)
    args.docs = args.docs.resolve()
    if args.check:
        problems = check(args.docs)
        for line in problems:
            print(line, file=sys.stderr)
        if not problems:
            print(f"{len(REGIONS)} generated regions in {args.docs.name}/ are up to date")
        return 1 if problems else 0
    changed = regenerate(args.docs)
    print("\n".join(f"rewrote {p.relative_to(args.docs.parent)}" for p in changed) or "nothing to rewrite")
    return 0


if __name__ == "__main__":
    sys.exit(main())
