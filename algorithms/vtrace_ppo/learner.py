"""``VTracePPOTorchLearner``: the V-trace PPO loss on IMPALA's asynchronous learner thread.

Per train batch (trajectory chunks of ``rollout_fragment_length`` steps, each followed by one
bootstrap-only step that RLlib appends, ``LOSS_MASK`` = 0 there):

1. Before the first pass, ``π_prox``'s log-probabilities of the taken actions (no gradient): the
   current policy's (``tau`` = 1), or those of the proximal policy whose weights follow the policy's as
   an EWMA, ``θ_prox ← τ θ + (1 − τ) θ_prox`` after every update (Hilton et al. 2021, "Batch
   size-invariance for policy optimization"), so that the clip also bounds the drift over several
   batches; and the policy lag ``n_updates − version(weights that sampled the step)``; steps
   older than ``max_policy_lag`` get weight 0 and are counted as dropped.
2. Each of ``num_epochs`` passes: V-trace (``algorithms.ops.vtrace``) with target ``π_prox``, behaviour
   ``μ``, values ``V = σ v_φ + μ_V``; loss ``algorithms.ops.losses`` (clipped surrogate on the
   (normalised) ``A^pg``, value loss on PopArt-normalised ``v_s``, entropy bonus, optional KL). With
   ``shuffle_batch_per_epoch`` V-trace runs once in step 1 (batch-start critic) and the passes take
   minibatches of shuffled single steps.
3. After the update: PopArt statistics move toward the batch's ``v_s`` (outputs preserved), the
   KL coefficient adapts toward ``kl_target``, and ``θ_prox`` takes its EWMA step.
"""

from __future__ import annotations

import threading
from typing import Any, NamedTuple

import torch
from ray.rllib.algorithms.impala.impala_learner import IMPALALearner
from ray.rllib.algorithms.impala.torch.impala_torch_learner import IMPALATorchLearner
from ray.rllib.core import ALL_MODULES
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.learner import Learner
from ray.rllib.core.learner.torch.torch_learner import TorchLearner
from ray.rllib.core.learner.training_data import TrainingData
from ray.rllib.core.learner.utils import make_target_network, update_target_network
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import NUM_ENV_STEPS_SAMPLED_LIFETIME, WEIGHTS_SEQ_NO
from ray.rllib.utils.schedules.scheduler import Scheduler

from algorithms.ops.losses import (
    adapt_kl_coeff,
    clipped_surrogate_loss,
    masked_mean,
    normalize_advantages,
    value_loss,
)
from algorithms.ops.popart import PopArt
from algorithms.ops.vtrace import VTraceReturns, vtrace
from algorithms.rllib_compat import IMPALALearnerInternals, make_time_major
from algorithms.transport.learner_queue import DropOldestQueue
from algorithms.vtrace_ppo.kickstarting import TEACHER_ACTIONS, kickstart_loss

PROX_LOGP = "prox_logp"
PROX_POLICY = "prox_policy"  # the learner state's key of the EWMA proximal policies' weights
POLICY_LAG = "policy_lag"
FRESH = "fresh"
# With shuffle_batch_per_epoch: the V-trace targets and the batch-start values, per step.
VS_TARGET = "vtrace_vs"
PG_ADVANTAGE = "vtrace_pg_advantage"
VALUE_AT_START = "value_at_batch_start"


def _selected(name: str, components: Any, not_components: Any) -> bool:
    """Whether a ``get_state(components, not_components=...)`` call asks for component ``name``: every
    component when ``components`` is None, minus ``not_components`` (each a name or a collection of names)."""

    def names(c: Any) -> set[str]:
        return {c} if isinstance(c, str) else set(c or ())

    return (components is None or name in names(components)) and name not in names(not_components)


class _Targets(NamedTuple):
    """V-trace returns and the time-major mask, step weights and values they were computed with."""

    vtrace: VTraceReturns
    mask: torch.Tensor
    weights: torch.Tensor
    values: torch.Tensor


class InProcessEpisodes(list):
    """Episodes that the driver hands to its own learner (``num_learners=0``) where IMPALA's loop expects
    an ``ObjectRef``: the loop passes them through as they are and ``update`` takes them by reference, where
    a ref would cost a ``ray.put`` (serialise into the object store) and a ``ray.get`` in the same process."""


class BatchStatistics:
    """The value targets ``v_s`` and KL terms of every minibatch of one batch's update (all passes), so
    that PopArt and the adaptive β see the whole batch, not its last minibatch."""

    def __init__(self) -> None:
        self.targets: list[torch.Tensor] = []
        self.kls: list[torch.Tensor] = []
        self.weights: list[int] = []

    def add(self, targets: torch.Tensor, kl: torch.Tensor) -> None:
        self.targets.append(targets.detach())
        self.kls.append(kl.detach())
        self.weights.append(int(targets.numel()))

    def whole_batch(self) -> tuple[torch.Tensor, float]:
        """All targets, and the minibatches' KL means weighted by their step counts; a minibatch with a
        non-finite target or KL (its update was skipped) is left out."""
        keep = [
            i
            for i, (t, k) in enumerate(zip(self.targets, self.kls, strict=True))
            if torch.isfinite(t).all() and torch.isfinite(k)
        ]
        if not keep:
            return torch.zeros(0), 0.0
        targets = torch.cat([self.targets[i] for i in keep])
        w = torch.tensor([self.weights[i] for i in keep], dtype=torch.float32).clamp(min=1e-8)
        kls = torch.stack([self.kls[i] for i in keep]).float().cpu()
        return targets, float((kls * w).sum() / w.sum())


class _ResultsReady(threading.Event):
    """The learner thread sets this when it has results; ``IMPALALearner.update()`` waits on it every
    ``broadcast_interval`` calls. Here that wait only looks, so a driver that hosts the learner goes on
    collecting samples (and its runners on sampling) while the learner thread trains; the results come
    with a later call, and what the learner cannot keep up with is dropped from its queue and counted."""

    def wait(self, timeout: float | None = None) -> bool:
        return super().wait(0)


class VTracePPOTorchLearner(IMPALALearnerInternals, IMPALATorchLearner):
    """Learner for :class:`algorithms.vtrace_ppo.VTracePPO` (one module, torch, DDP-capable)."""

    @override(IMPALALearner)
    def build(self) -> None:
        if not self.config.num_gpus_per_learner:
            # Torch defaults to one thread per core of the machine; a CPU learner gets the cores it
            # was given (the driver's learner: one), so it does not take the env runners' cores.
            cpus = self.config.num_cpus_per_learner
            torch.set_num_threads(max(1, int(cpus)) if isinstance(cpus, (int, float)) else 1)
        self.install_learner_thread_in_queue(
            DropOldestQueue(
                maxsize=self.config.learner_queue_size,
                size_of=lambda item: int(item[0].env_steps()) if isinstance(item, tuple) else 0,
                on_drop=self._count_dropped_batch_as_done,
                wait_while=self.learner_thread_alive if self.config.learner_queue_full == "wait" else None,
            )
        )
        super().build()
        if self.config.num_learners == 0:  # the driver's own learner (remote ones keep RLlib's wait)
            self.replace_results_event(_ResultsReady())
        self._popart: dict[str, PopArt] = {}
        self._kl_coeff: dict[str, float] = {}
        self._batch_stats: dict[str, BatchStatistics] = {}
        self._prox: dict[str, torch.nn.Module] = {}
        self._kickstart: dict[str, Scheduler] = {}
        self._queue_dropped_logged = 0

    @override(TorchLearner)
    def configure_optimizers_for_module(self, module_id: str, config: Any = None) -> None:
        """RLlib's Adam, with the multi-tensor (``foreach``) step also on CPU, where torch would otherwise
        loop over the parameters in Python (per-tensor overhead dominates these small networks' steps)."""
        params = self.get_parameters(self.module[module_id])
        self.register_optimizer(
            module_id=module_id,
            optimizer=torch.optim.Adam(params, foreach=True),
            params=params,
            lr_or_lr_schedule=config.lr,
        )

    @staticmethod
    @override(TorchLearner)
    def _set_optimizer_lr(optimizer: torch.optim.Optimizer, lr: Any) -> None:
        """A Python float: RLlib sets a schedule's first value as a 0-d tensor, which the multi-tensor
        Adam step refuses (``lr as a Tensor is not supported ... foreach=True``)."""
        for group in optimizer.param_groups:
            group["lr"] = float(lr)

    def _count_dropped_batch_as_done(self, item: Any) -> None:
        """An evicted batch never reaches the learner thread: the thread counts it after its next update
        (``fold_dropped_batches``)."""
        self.count_dropped_batch()

    @override(IMPALALearner)
    def update(self, training_data: TrainingData, **kwargs):
        refs = training_data.episodes_refs
        if refs and any(isinstance(r, InProcessEpisodes) for r in refs):
            # The in-process lists as they are; any real refs resolved by RLlib's own ``solve_refs``.
            fetched = TrainingData(episodes_refs=[r for r in refs if not isinstance(r, InProcessEpisodes)])
            if fetched.episodes_refs:
                fetched.solve_refs()
            in_process = [episode for r in refs if isinstance(r, InProcessEpisodes) for episode in r]
            training_data.episodes = in_process + (fetched.episodes or [])
            training_data.episodes_refs = None
        return super().update(training_data, **kwargs)

    # --- per batch, before the passes -----------------------------------------------------------
    @override(Learner)
    def _create_iterator_if_necessary(self, *, training_data, **kwargs):
        batch = training_data.batch
        if batch is not None:
            for mid, module_batch in batch.policy_batches.items():
                self._prepare_batch(mid, module_batch)
        return super()._create_iterator_if_necessary(training_data=training_data, **kwargs)

    @torch.no_grad()
    def _prepare_batch(self, mid: str, b: Any) -> None:
        cfg = self.config.get_config_for_module(mid)
        module = self.module[mid].unwrapped()
        prox = self._prox_policy(mid)
        # actor only: no critic pass needed
        inputs = (prox or module).forward_inference(b)[Columns.ACTION_DIST_INPUTS]
        dist = module.get_train_action_dist_cls().from_logits(inputs)
        b[PROX_LOGP] = dist.logp(b[Columns.ACTIONS]).detach()
        mask = b[Columns.LOSS_MASK].bool()
        lag = (self.weights_seq_no - b[WEIGHTS_SEQ_NO]).float()
        fresh = mask if cfg.max_policy_lag is None else mask & (lag <= cfg.max_policy_lag)
        b[POLICY_LAG] = lag
        b[FRESH] = fresh.float()
        if cfg.shuffle_batch_per_epoch:
            # Targets once, from the batch-start critic (as PPO's GAE from the rollout's values); then the
            # steps no longer need their trajectory order, and are shuffled (RLlib reshuffles every pass).
            targets = self._vtrace_targets(module, cfg, b, module.compute_normalized_values(b[Columns.OBS]))
            flat = lambda x: x.transpose(0, 1).reshape(-1)  # noqa: E731  (time-major [T, B] → the batch's rows)
            b[VS_TARGET], b[PG_ADVANTAGE] = flat(targets.vtrace.vs), flat(targets.vtrace.pg_advantages)
            b[VALUE_AT_START], b[FRESH] = flat(targets.values), flat(targets.weights)
            b.shuffle()
        real = lag[mask]
        trained_steps = int(fresh.sum())
        stale_steps = int(mask.sum()) - trained_steps
        self.metrics.log_value((mid, "policy_lag_mean"), real.mean() if real.numel() else 0.0, window=1)
        self.metrics.log_value((mid, "policy_lag_max"), real.max() if real.numel() else 0.0, window=1)
        self.metrics.log_value((mid, "num_env_steps_dropped_stale"), stale_steps, reduce="lifetime_sum")
        # each sampled step once, however many passes and minibatches train on it (RLlib's own
        # num_env_steps_trained counts the whole batch again at every minibatch update)
        self.metrics.log_value((ALL_MODULES, "num_env_steps_trained_distinct"), trained_steps, reduce="lifetime_sum")
        q = self.learner_thread_in_queue
        self.metrics.log_value((ALL_MODULES, "learner_queue_depth"), q.qsize(), window=1)
        dropped = q.dropped_steps - self._queue_dropped_logged
        self._queue_dropped_logged = q.dropped_steps
        self.metrics.log_value((ALL_MODULES, "num_env_steps_dropped_queue"), dropped, reduce="lifetime_sum")

    # --- loss -----------------------------------------------------------------------------------
    @override(Learner)
    def compute_loss_for_module(self, *, module_id: str, config, batch: dict, fwd_out: dict) -> torch.Tensor:
        module = self.module[module_id].unwrapped()
        dist = module.get_train_action_dist_cls().from_logits(fwd_out[Columns.ACTION_DIST_INPUTS])
        mu, sigma = module.value_mean, module.value_std
        if config.shuffle_batch_per_epoch:  # single steps; the targets were computed before the passes

            def tm(x: torch.Tensor) -> torch.Tensor:
                return x

            mask, weights = batch[Columns.LOSS_MASK].float(), batch[FRESH]
            vt = VTraceReturns(vs=batch[VS_TARGET], pg_advantages=batch[PG_ADVANTAGE])
            values = batch[VALUE_AT_START]
            v_norm = fwd_out[Columns.VF_PREDS]
        else:
            T = config.get_rollout_fragment_length()

            def tm(x: torch.Tensor) -> torch.Tensor:
                return make_time_major(x, trajectory_len=T, recurrent_seq_len=None)

            v_norm = tm(fwd_out[Columns.VF_PREDS])  # critic output, normalised units
            targets = self._vtrace_targets(module, config, batch, fwd_out[Columns.VF_PREDS])
            vt, mask, weights, values = targets.vtrace, targets.mask, targets.weights, targets.values
        logp = tm(dist.logp(batch[Columns.ACTIONS]))
        prox_logp = tm(batch[PROX_LOGP])
        behaviour_logp = tm(batch[Columns.ACTION_LOGP])
        advantages = vt.pg_advantages
        if config.normalize_advantages:
            advantages = normalize_advantages(advantages, weights)
        policy_loss, clip_fraction = clipped_surrogate_loss(logp, prox_logp, advantages, weights, config.clip_param)
        targets = (vt.vs - mu) / sigma if config.normalize_values else vt.vs
        vf_loss = value_loss(v_norm, targets, weights)
        entropy = masked_mean(tm(dist.entropy()), weights)
        entropy_coeff = self.entropy_coeff_schedulers_per_module[module_id].get_current_value()
        total = policy_loss + config.vf_loss_coeff * vf_loss - entropy_coeff * entropy

        behaviour = module.get_train_action_dist_cls().from_logits(batch[Columns.ACTION_DIST_INPUTS])
        kl = masked_mean(tm(behaviour.kl(dist)), weights)
        if config.use_kl_loss:
            total = total + self._kl_coeff.setdefault(module_id, config.kl_coeff) * kl
        kickstart = {}
        if TEACHER_ACTIONS in batch:  # L_KS (algorithms.vtrace_ppo.kickstarting)
            mean = fwd_out[Columns.ACTION_DIST_INPUTS][..., : batch[TEACHER_ACTIONS].shape[-1]]
            flat_weights = weights if config.shuffle_batch_per_epoch else weights.transpose(0, 1).reshape(-1)
            ks_loss = kickstart_loss(mean, batch[TEACHER_ACTIONS], flat_weights, config.kickstart_shortfall_weights)
            ks_coeff = self._kickstart_coeff(module_id).get_current_value()
            total = total + ks_coeff * ks_loss
            kickstart = {"kickstart_loss": ks_loss, "kickstart_coeff": ks_coeff}

        with torch.no_grad():
            ratio = torch.exp(prox_logp - behaviour_logp)
            rho_bar = config.vtrace_clip_rho_threshold
            rho_clipped = (ratio > rho_bar).float() if rho_bar is not None else torch.zeros_like(ratio)
            explained_var = 1.0 - torch.var((vt.vs - values)[mask > 0]) / torch.var(vt.vs[mask > 0]).clamp(min=1e-8)
        self._batch_stats.setdefault(module_id, BatchStatistics()).add(vt.vs[weights > 0], kl)
        self.metrics.log_dict(
            {
                "policy_loss": policy_loss,
                "vf_loss": vf_loss,
                "entropy": entropy,
                "mean_kl": kl,
                "kl_coeff": self._kl_coeff.get(module_id, config.kl_coeff) if config.use_kl_loss else 0.0,
                "ppo_clip_fraction": clip_fraction,
                "rho_mean": masked_mean(ratio, mask),
                "rho_clip_fraction": masked_mean(rho_clipped, mask),
                "vs_mean": masked_mean(vt.vs, mask),
                "value_mean": mu,
                "value_std": sigma,
                "explained_variance": explained_var,
                **kickstart,
            },
            key=module_id,
            window=1,
        )
        return total

    @torch.no_grad()
    def _vtrace_targets(self, module: Any, config: Any, batch: dict, v_norm: torch.Tensor) -> _Targets:
        """V-trace (target ``π_prox``, behaviour ``μ``) over the batch's time-major rows, from the critic's
        normalised outputs ``v_norm`` (``[B·T]``): values ``V = σ v_φ + μ_V``, each row bootstrapped from
        the first value of the next."""
        T = config.get_rollout_fragment_length()

        def tm(x: torch.Tensor) -> torch.Tensor:
            return make_time_major(x, trajectory_len=T, recurrent_seq_len=None)

        mask = tm(batch[Columns.LOSS_MASK].float())
        # The last time-major step has no successor in this (mini)batch: its bootstrap value would be
        # arbitrary, so it is treated like a bootstrap-only step (the step before still uses its V).
        mask[-1, -1] = 0.0
        weights = tm(batch[FRESH]) * mask
        values = module.value_std * tm(v_norm) + module.value_mean
        bootstrap = torch.cat([values[0][1:], values[0][:1]])  # first value of the next row
        discounts = config.gamma * (1.0 - tm(batch[Columns.TERMINATEDS].float())) * mask
        vt = vtrace(
            tm(batch[Columns.ACTION_LOGP]),
            tm(batch[PROX_LOGP]),
            tm(batch[Columns.REWARDS].float()),
            values,
            bootstrap,
            discounts,
            clip_rho_threshold=config.vtrace_clip_rho_threshold,
            clip_c_threshold=config.vtrace_clip_c_threshold,
            clip_pg_rho_threshold=config.vtrace_clip_pg_rho_threshold,
            lambda_=config.lambda_,
            mask=mask,
        )
        return _Targets(vtrace=vt, mask=mask, weights=weights, values=values)

    def _kickstart_coeff(self, mid: str) -> Scheduler:
        """λ_KS's schedule for module ``mid`` (``kickstart_coeff``: a number or ``[[t, λ], ...]``)."""
        if mid not in self._kickstart:
            # A CPU scalar (as RLlib's own Scheduler.update leaves its values): it multiplies a GPU loss too.
            self._kickstart[mid] = Scheduler(
                fixed_value_or_schedule=self.config.get_config_for_module(mid).kickstart_coeff, framework="torch"
            )
        return self._kickstart[mid]

    @override(IMPALALearner)
    def before_gradient_based_update(self, *, timesteps: dict[str, Any]) -> None:
        super().before_gradient_based_update(timesteps=timesteps)
        for mid in self._kickstart:
            self._kickstart[mid].update(timestep=timesteps.get(NUM_ENV_STEPS_SAMPLED_LIFETIME, 0))

    # --- per batch, after the passes ------------------------------------------------------------
    @override(Learner)
    def after_gradient_based_update(self, *, timesteps: dict[str, Any]) -> None:
        super().after_gradient_based_update(timesteps=timesteps)
        self.metrics.log_value((ALL_MODULES, "num_learner_updates"), 1, reduce="lifetime_sum")
        for mid in list(self._batch_stats):
            cfg = self.config.get_config_for_module(mid)
            module = self.module[mid].unwrapped()
            targets, kl = self._batch_stats.pop(mid).whole_batch()
            if cfg.normalize_values:  # also with no targets: every rank must join PopArt's all-reduce
                popart = self._popart.setdefault(mid, PopArt(beta=cfg.value_norm_beta))
                popart.update(targets, module.value_mean, module.value_std, module.value_head)
            if cfg.use_kl_loss:
                self._kl_coeff[mid] = adapt_kl_coeff(
                    self._kl_coeff.get(mid, cfg.kl_coeff), kl, cfg.kl_target, cfg.kl_coeff_min
                )
            prox = self._prox_policy(mid)
            if prox is not None:
                update_target_network(main_net=module, target_net=prox, tau=cfg.tau)
        self.fold_dropped_batches()

    def _prox_policy(self, mid: str) -> torch.nn.Module | None:
        """The EWMA proximal policy of module ``mid`` (a weight copy of the whole module, made from its
        current weights on first use), or None with ``tau`` = 1, where ``π_prox`` is the module itself."""
        if self.config.get_config_for_module(mid).tau >= 1.0:
            return None
        if mid not in self._prox:
            self._prox[mid] = make_target_network(self.module[mid].unwrapped())
        return self._prox[mid]

    # --- state, read or set while the learner thread trains ----------------------------------------
    @override(TorchLearner)
    def _update(self, batch: dict[str, Any]) -> Any:
        """One minibatch step (forward, backward, optimizer step) under IMPALA's model lock, so that a
        ``set_state`` from another thread (a restore into a running algorithm) waits for it: parameters
        changed in place under autograd kill the learner thread, and training stops."""
        with self.model_lock:
            return super()._update(batch)

    @override(TorchLearner)
    def apply_gradients(self, gradients_dict: dict[Any, torch.Tensor]) -> None:
        """Skip the optimizer step (and count it) when any gradient is NaN or ±inf: RLlib's would zero
        them and step anyway, which moves Adam's moments and the weights on a poisoned batch. With
        several learners the gradients are all-reduced first, so every rank skips the same step."""
        grads = [g for g in gradients_dict.values() if g is not None]
        # one fused norm over all gradients: it is non-finite iff some entry is (or it overflows float)
        if grads and not bool(torch.isfinite(torch.nn.utils.get_total_norm(grads))):
            self.metrics.log_value((ALL_MODULES, "num_updates_skipped_non_finite"), 1, reduce="lifetime_sum")
            return
        super().apply_gradients(gradients_dict)

    @override(Learner)
    def get_state(self, *args, **kwargs) -> dict[str, Any]:
        with self.model_lock:  # re-entrant: the learner thread takes it too, around its own get_state
            state = super().get_state(*args, **kwargs)
        state["kl_coeff"] = dict(self._kl_coeff)
        components = args[0] if args else kwargs.get("components")
        if _selected(PROX_POLICY, components, kwargs.get("not_components")):
            state[PROX_POLICY] = {mid: {k: v.cpu() for k, v in p.state_dict().items()} for mid, p in self._prox.items()}
        return state

    @override(Learner)
    def set_state(self, state: dict[str, Any]) -> None:
        with self.model_lock:
            super().set_state(state)
            for mid, weights in state.get(PROX_POLICY, {}).items():
                if mid in self.module.keys():
                    self._prox.pop(mid, None)
                    prox = self._prox_policy(mid)
                    if prox is not None:
                        prox.load_state_dict(weights)
        self._kl_coeff.update(state.get("kl_coeff", {}))

    @override(Learner)
    def restore_from_path(self, *args, **kwargs) -> None:
        with self.model_lock:  # RLlib restores the RLModule by its own restore_from_path, not set_state
            super().restore_from_path(*args, **kwargs)
