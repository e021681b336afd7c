"""``drover tune``: a Ray Tune search over the registered ``"VTracePPO"`` trainable.

Search terms are ``key=dist:args`` with ``key`` a training setting (``lr``), ``env.KEY`` or
``model.KEY`` and ``dist`` one of ``loguniform:LOW:HIGH``, ``uniform:LOW:HIGH``, ``randint:LOW:HIGH``
(HIGH exclusive), ``choice:V1,V2,...`` (one drawn per trial) or ``grid:V1,V2,...`` (every value, once per
``--num-samples``); the values are JSON, and ``[V1, V2, ...]`` (a JSON array) holds values with commas
such as ``env.reward_weights=grid:[{"collision": 50}, {"collision": 800}]``. Every term is validated
before Ray starts by building the config at its bounds (or with each value). ASHA stops weak trials at
rungs measured in env steps; PBT copies the best trials' weights and perturbs the searched settings;
``fifo`` runs every trial to the end. The experiment is
stored under ``OUTPUT/search`` and ``--resume`` continues it after an interruption (Tune's restore).
At the end: a results table and ``OUTPUT/best_config.json`` (settings, return, checkpoint path of every
trial and of the best); every trial's last checkpoint gets a ``drover_experiment.json`` so ``drover
evaluate`` can run it.
"""

from __future__ import annotations

import copy
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.checkpoints import record_written
from app.experiment import EXPERIMENT_FILE, Experiment, UsageError
from app.metrics import finite_or_none

METRIC = "env_runners/episode_return_mean"
STEPS = "env_runners/num_env_steps_sampled_lifetime"
DISTRIBUTIONS = ("loguniform", "uniform", "randint", "choice", "grid")
SCHEDULERS = ("asha", "pbt", "fifo")
EXPERIMENT_NAME = "search"


@dataclass
class SearchTerm:
    """One ``--search`` item: where the value goes (section, key) and its distribution."""

    section: str  # "training", "env" or "model"
    key: str
    dist: str
    args: list[Any]

    @property
    def label(self) -> str:
        return self.key if self.section == "training" else f"{self.section}.{self.key}"

    def candidates(self) -> list[Any]:
        """Values that bound the search (validated before Ray starts)."""
        if self.dist in ("choice", "grid"):
            return list(self.args)
        low, high = self.args
        return [low, high - 1] if self.dist == "randint" else [low, high]

    def domain(self):
        from ray import tune

        if self.dist == "choice":
            return tune.choice(self.args)
        if self.dist == "grid":
            return tune.grid_search(self.args)
        return {"loguniform": tune.loguniform, "uniform": tune.uniform, "randint": tune.randint}[self.dist](*self.args)


def parse_search(items: list[str]) -> list[SearchTerm]:
    """``["lr=loguniform:1e-4:1e-3", "entropy_coeff=choice:0,0.01"]`` → search terms; UsageError otherwise."""
    terms = []
    for item in items:
        key, sep, spec = item.partition("=")
        dist, _, rest = spec.partition(":")
        if not sep or not key or dist not in DISTRIBUTIONS or not rest:
            raise UsageError(
                f"--search {item!r}: expected key=DIST:ARGS with DIST one of {', '.join(DISTRIBUTIONS)} "
                "(e.g. lr=loguniform:1e-4:1e-3, entropy_coeff=choice:0,0.01)"
            )
        section, dot, name = key.partition(".")
        if dot and section not in ("env", "model"):
            raise UsageError(f"--search {item!r}: prefix {section!r}; allowed prefixes: env, model or none")
        section, key = (section, name) if dot else ("training", key)
        if dist in ("choice", "grid"):
            args = _values(rest)
            if not args:
                raise UsageError(f"--search {item!r}: {dist} needs at least one value")
        else:
            parts = rest.split(":")
            try:
                args = [int(p) for p in parts] if dist == "randint" else [float(p) for p in parts]
            except ValueError:
                args = []
            if len(args) != 2 or not args[0] < args[1] or (dist == "loguniform" and args[0] <= 0):
                raise UsageError(
                    f"--search {item!r}: {dist} needs LOW:HIGH with LOW < HIGH"
                    + (" and LOW > 0" if dist == "loguniform" else "")
                    + (" (integers)" if dist == "randint" else "")
                )
        terms.append(SearchTerm(section, key, dist, args))
    labels = [t.label for t in terms]
    if len(set(labels)) != len(labels):
        raise UsageError(f"--search: a key appears twice ({', '.join(labels)})")
    return terms


def _values(text: str) -> list[Any]:
    """``V1,V2,...`` (each JSON, or a bare string) or one JSON array ``[V1, V2, ...]``."""
    if text.lstrip().startswith("["):
        try:
            values = json.loads(text)
        except json.JSONDecodeError as err:
            raise UsageError(f"--search values {text!r}: not a JSON array ({err.msg})") from None
        if isinstance(values, list):
            return values
    return [_json(v) for v in text.split(",")]


def _json(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def with_values(experiment: Experiment, values: dict[tuple[str, str], Any]) -> Experiment:
    """A copy of ``experiment`` with ``{(section, key): value}`` added to its overrides."""
    out = copy.deepcopy(experiment)
    for (section, key), value in values.items():
        out.overrides.setdefault(section, {})[key] = value
    return out


def validate_search(experiment: Experiment, terms: list[SearchTerm]) -> None:
    """Build the config with each term at each of its candidates; UsageError naming the term."""
    experiment.build_config()
    for term in terms:
        for value in term.candidates():
            try:
                with_values(experiment, {(term.section, term.key): value}).build_config()
            except UsageError as err:
                raise UsageError(f"--search {term.label}: {value!r} fails: {err}") from None


def _param_space(experiment: Experiment, terms: list[SearchTerm]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Tune's param space (the config as a dict with domains at the searched keys) and PBT's mutations."""
    space = experiment.build_config().to_dict()
    mutations: dict[str, Any] = {}
    for term in terms:
        where = {"training": (space, mutations), "env": None, "model": None}[term.section]
        if where is None:
            name = "env_config" if term.section == "env" else "_model_config"
            space[name] = dict(space.get(name) or {})
            where = (space[name], mutations.setdefault(name, {}))
        where[0][term.key] = term.domain()
        where[1][term.key] = term.domain()
    return space, mutations


def _scheduler(name: str, stop_timesteps: int, mutations: dict[str, Any], perturbation_interval: int | None):
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler, PopulationBasedTraining

    if name == "fifo":
        return FIFOScheduler()
    if name == "asha":
        return ASHAScheduler(
            time_attr=STEPS, max_t=stop_timesteps, grace_period=max(stop_timesteps // 8, 1), reduction_factor=2
        )
    # The first iterations report no env steps and no return yet: PBT waits for them (require_attrs off).
    return PopulationBasedTraining(
        time_attr=STEPS,
        perturbation_interval=perturbation_interval or max(stop_timesteps // 8, 1),
        hyperparam_mutations=mutations,
        require_attrs=False,
    )


def _searched_values(config: dict[str, Any], terms: list[SearchTerm]) -> dict[str, Any]:
    out = {}
    for term in terms:
        node = (
            config
            if term.section == "training"
            else config.get("env_config" if term.section == "env" else "_model_config", {})
        )
        out[term.label] = node.get(term.key)
    return out


def run_search(
    experiment: Experiment,
    terms: list[SearchTerm],
    num_samples: int,
    scheduler: str,
    max_concurrent: int,
    stop_timesteps: int,
    output: Path,
    resume: bool = False,
    perturbation_interval: int | None = None,
) -> dict[str, Any]:
    """Run (or resume) the search; returns what it writes to ``best_config.json``. PBT exploits and
    explores every ``perturbation_interval`` env steps (an eighth of ``stop_timesteps`` when None)."""
    if scheduler not in SCHEDULERS:
        raise UsageError(f"--scheduler {scheduler!r}; allowed values: {', '.join(SCHEDULERS)}")
    if perturbation_interval is not None and scheduler != "pbt":
        raise UsageError(f"--perturbation-interval is for --scheduler pbt, not {scheduler!r}")
    if scheduler == "pbt" and not terms:
        raise UsageError("--scheduler pbt needs at least one --search term to perturb")
    if scheduler == "pbt" and any(t.dist == "grid" for t in terms):
        raise UsageError("--scheduler pbt perturbs values, a grid term fixes them; allowed: choice or a range with pbt")
    validate_search(experiment, terms)
    output = output.resolve()
    if resume and not (output / EXPERIMENT_NAME).exists():
        raise UsageError(f"--resume: no Tune experiment under {str(output / EXPERIMENT_NAME)!r}")

    from ray import tune

    from app.train import init_ray

    # The first iterations finish no episode, so their results carry no return yet.
    os.environ["TUNE_DISABLE_STRICT_METRIC_CHECKING"] = "1"
    space, mutations = _param_space(experiment, terms)
    pbt = scheduler == "pbt"
    per_trial = experiment.num_env_runners + max(experiment.num_learners, 1)
    init_ray(num_cpus=per_trial * max_concurrent + 1, env_vars=experiment.worker_env_vars())
    if resume:
        tuner = tune.Tuner.restore(
            str(output / EXPERIMENT_NAME),
            trainable="VTracePPO",
            param_space=space,
            resume_unfinished=True,
            resume_errored=True,
        )
    else:
        tuner = tune.Tuner(
            "VTracePPO",
            param_space=space,
            tune_config=tune.TuneConfig(
                metric=METRIC,
                mode="max",
                num_samples=num_samples,
                scheduler=_scheduler(scheduler, stop_timesteps, mutations, perturbation_interval),
                max_concurrent_trials=max_concurrent,
            ),
            run_config=tune.RunConfig(
                name=EXPERIMENT_NAME,
                storage_path=str(output),
                stop={STEPS: stop_timesteps},
                # PBT saves the upper quantile's trials itself at every perturbation, and clones from those
                # saves: the periodic ones need not be frequent, only kept long enough to be cloned.
                checkpoint_config=tune.CheckpointConfig(
                    checkpoint_at_end=True, num_to_keep=4 if pbt else 2, checkpoint_frequency=10
                ),
                verbose=1,
            ),
        )
    grid = tuner.fit()
    rows = []
    for result in grid:  # type: ignore[attr-defined]  # Ray's ResultGrid iterates via __getitem__/__len__
        history = result.metrics_dataframe
        returns = history[METRIC].dropna() if history is not None and METRIC in history else []
        runners = (result.metrics or {}).get("env_runners", {})
        rows.append(
            {
                "trial": str((result.metrics or {}).get("trial_id") or Path(result.path).name),
                "path": result.path,
                "params": _searched_values(result.config, terms),
                "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
                "episode_return_mean": finite_or_none(runners.get("episode_return_mean")),
                "best_episode_return_mean": finite_or_none(max(returns)) if len(returns) else None,
                "error": str(result.error).splitlines()[0] if result.error else None,
                "checkpoint": result.checkpoint.path if result.checkpoint else None,
            }
        )
    for row in rows:  # every trial's last checkpoint can be evaluated, exported or served
        if row["checkpoint"]:
            values = {(t.section, t.key): row["params"][t.label] for t in terms}
            _write_experiment(Path(row["checkpoint"]), with_values(experiment, values))
    print(format_table(rows))
    best = grid.get_best_result(metric=METRIC, mode="max", scope="all") if rows else None
    summary: dict[str, Any] = {"metric": METRIC, "mode": "max", "trials": rows}
    if best is not None and best.config is not None:
        params = _searched_values(best.config, terms)
        best_row = next(r for r in rows if r["path"] == best.path)
        checkpoint = best.checkpoint.path if best.checkpoint else None
        if checkpoint:
            _write_experiment(
                Path(checkpoint), with_values(experiment, {(t.section, t.key): params[t.label] for t in terms})
            )
        summary.update(
            {
                "best_trial": best_row["trial"],
                "best_params": params,
                "best_episode_return_mean": best_row["best_episode_return_mean"],
                "checkpoint": checkpoint,
                "config": with_values(experiment, {(t.section, t.key): params[t.label] for t in terms}).resolved(),
            }
        )
    (output / "best_config.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def _write_experiment(checkpoint: Path, experiment: Experiment) -> None:
    """The trial's settings as ``drover train`` writes them, so that ``drover evaluate`` needs no flag."""
    (checkpoint / EXPERIMENT_FILE).write_text(json.dumps(experiment.resolved(), indent=2, default=str))
    record_written(checkpoint)


def format_table(rows: list[dict[str, Any]]) -> str:
    """A plain-text results table, best first."""
    rows = sorted(
        rows, key=lambda r: -(r["best_episode_return_mean"] if r["best_episode_return_mean"] is not None else -math.inf)
    )
    keys = sorted({k for r in rows for k in r["params"]})
    header = ["trial", *keys, "env_steps", "return", "best_return", "status"]
    lines = [header]
    for r in rows:
        lines.append(
            [
                r["trial"],
                *(_cell(r["params"].get(k)) for k in keys),
                f"{r['env_steps']:,}",
                _cell(r["episode_return_mean"]),
                _cell(r["best_episode_return_mean"]),
                "error" if r["error"] else "ok",
            ]
        )
    widths = [max(len(str(line[i])) for line in lines) for i in range(len(header))]
    return "\n".join("  ".join(str(c).ljust(w) for c, w in zip(line, widths, strict=True)) for line in lines)


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "-" if value is None else str(value)
