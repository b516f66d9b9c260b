"""rsl-rl's PPO with an update that never waits for the GPU, and on CUDA replays each mini-batch as one graph.

rsl-rl's `PPO.update` reads three losses back to the host and compares the KL with the target on the host at
every mini-batch (5 epochs x 4 mini-batches: ~100 device synchronizes per update on an H100 profile of 8 batched
experts, tools/ppo_profile.py). Each read idles the GPU while Python launches the next mini-batch's kernels: the
update ran at 43 % GPU-busy. Here the adaptive learning rate is a device tensor that the fused Adam reads
directly, changed by the same rule with `torch.where`, and the losses are summed on the device and read once
per update. Rollout, returns, storage, checkpoints and every other method are rsl-rl's.

Without host reads the update is launch-bound: ~230 kernels per mini-batch (gather, forward, backward, clip,
Adam), ~40 us of Python dispatch each. On CUDA (`cuda_graph_update`, default on) the whole mini-batch step -
gather by a static index buffer, losses, backward, gradient clip, the device learning-rate rule, fused Adam
(`capturable`) and the loss sums - is captured once as a CUDA graph and replayed for every mini-batch after
(torch.cuda.graph's whole-network capture). The first three mini-batches of the first update run eagerly on a
side stream (the warm-up capture needs: Adam state, cuBLAS workspaces); the graph is captured again when the
storage's tensors move, when parameters are frozen or unfrozen, or when the learning-rate schedule changes.
Observation normalisers reassign their `_std` on update: `_pin_buffers` copies the new values back into the
tensors the graph reads.

Configs that need the host anyway (multi-GPU all-reduce of the KL, RND, symmetry, recurrent models) run rsl-rl's
own update unchanged; mixed precision runs the host-free update eagerly (autocast's cast cache does not belong
in a graph).
"""

from __future__ import annotations

import warnings

import torch
from rsl_rl.algorithms import PPO

LR_MIN, LR_MAX, LR_FACTOR = 1e-5, 1e-2, 1.5
"""rsl-rl's adaptive schedule: lr / 1.5 above 2x the KL target, x 1.5 below half of it, within [1e-5, 1e-2]."""

WARMUP_MINI_BATCHES = 3
"""Eager mini-batches on a side stream before the capture (PyTorch's whole-network capture recipe)."""


def algorithm_class_name(stage) -> str:
    """rsl-rl `algorithm.class_name` of a stage config: this update unless `stage.sync_free_update` is false."""
    return "omnixtreme.algorithms.ppo:SyncFreePPO" if bool(stage.get("sync_free_update", True)) else "PPO"


def algorithm_config(stage, ppo: dict, graph_default: bool = True) -> dict:
    """rsl-rl `algorithm` config of a stage: class name, the stage's `ppo` settings and, for SyncFreePPO,
    `cuda_graph_update` (the stage key of that name; `graph_default` where the stage has none)."""
    cfg = {"class_name": algorithm_class_name(stage), **ppo}
    if cfg["class_name"] != "PPO":
        cfg["cuda_graph_update"] = bool(stage.get("cuda_graph_update", graph_default))
    return cfg


def default_mini_batch_indices(storage):
    """rsl-rl's `mini_batch_generator` shuffle as indices into the flattened samples: one randperm per update
    (the same draw as rsl-rl's), `num_mini_batches` slices of it per epoch."""

    def generator(num_mini_batches: int, num_epochs: int = 8):
        size = storage.num_envs * storage.num_transitions_per_env // num_mini_batches
        indices = torch.randperm(num_mini_batches * size, requires_grad=False, device=storage.device)
        for _ in range(num_epochs):
            for i in range(num_mini_batches):
                yield indices[i * size:(i + 1) * size]

    return generator


class SyncFreePPO(PPO):
    """PPO (rsl-rl) whose single-process update has no host reads inside the mini-batch loop."""

    def __init__(self, *args, optimizer: str = "adam", cuda_graph_update: bool = True, **kwargs) -> None:
        super().__init__(*args, optimizer=optimizer, **kwargs)
        self.sync_free = (optimizer == "adam" and not self.is_multi_gpu and self.rnd is None
                          and self.symmetry is None and not (self.actor.is_recurrent or self.critic.is_recurrent))
        self.graph_update = (self.sync_free and bool(cuda_graph_update) and not self.use_mixed_precision
                             and torch.device(self.device).type == "cuda")
        self._graph = None          # torch.cuda.CUDAGraph of one mini-batch step, once captured
        self._graph_key = None      # data pointers of the storage tensors it gathers from
        self._pinned = {}           # (module, buffer name) -> the tensor the graph reads
        if self.sync_free:
            # fused Adam takes the learning rate as a device tensor (and is one kernel for all parameters)
            self._lr = torch.tensor(float(self.learning_rate), device=self.device)
            params = [p for group in self.optimizer.param_groups for p in group["params"]]
            self.optimizer = torch.optim.Adam(params, lr=self._lr, fused=True, capturable=self.graph_update)
            self._sums = torch.zeros(3, device=self.device)  # value, surrogate, entropy of one update

    def _adapt_learning_rate(self, kl_mean: torch.Tensor) -> None:
        """rsl-rl's KL rule on the device: the next optimizer step reads the new rate from `self._lr`."""
        lr = self._lr
        lower = torch.clamp(lr / LR_FACTOR, min=LR_MIN)
        higher = torch.clamp(lr * LR_FACTOR, max=LR_MAX)
        too_far = kl_mean > self.desired_kl * 2.0
        too_close = (kl_mean < self.desired_kl / 2.0) & (kl_mean > 0.0)
        lr.copy_(torch.where(too_far, lower, torch.where(too_close, higher, lr)))

    def _sources(self) -> dict:
        """The flattened (step, world) samples the mini-batches gather from (views of the storage)."""
        st = self.storage
        return {"observations": st.observations.flatten(0, 1), "actions": st.actions.flatten(0, 1),
                "values": st.values.flatten(0, 1), "returns": st.returns.flatten(0, 1),
                "advantages": st.advantages.flatten(0, 1), "old_log_prob": st.actions_log_prob.flatten(0, 1),
                "old_params": tuple(p.flatten(0, 1) for p in st.distribution_params)}

    def _mini_batch_step(self, src: dict, idx: torch.Tensor) -> None:
        """One PPO mini-batch: gather `idx`, losses, backward, clip, Adam, loss sums into `self._sums`.
        Only device work, no host read: it runs eagerly or as the captured graph."""
        obs, actions = src["observations"][idx], src["actions"][idx]
        old_values, returns = src["values"][idx], src["returns"][idx]
        advantages, old_log_prob = src["advantages"][idx], src["old_log_prob"][idx]
        old_params = tuple(p[idx] for p in src["old_params"])
        if self.normalize_advantage_per_mini_batch:
            with torch.no_grad():
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        with torch.amp.autocast(device_type=torch.device(self.device).type, enabled=self.use_mixed_precision,
                                dtype=torch.bfloat16):
            self.actor(obs, stochastic_output=True)
            actions_log_prob = self.actor.get_output_log_prob(actions)
            values = self.critic(obs)
            entropy = self.actor.output_entropy
            if self.desired_kl is not None and self.schedule == "adaptive":
                with torch.no_grad():
                    kl = self.actor.get_kl_divergence(old_params, self.actor.output_distribution_params)
                    self._adapt_learning_rate(torch.mean(kl))

            ratio = torch.exp(actions_log_prob - torch.squeeze(old_log_prob))
            advantages = torch.squeeze(advantages)
            surrogate = -advantages * ratio
            surrogate_clipped = -advantages * torch.clamp(ratio, 1.0 - self.clip_param, 1.0 + self.clip_param)
            surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()
            if self.use_clipped_value_loss:
                value_clipped = old_values + (values - old_values).clamp(-self.clip_param, self.clip_param)
                value_loss = torch.max((values - returns).pow(2), (value_clipped - returns).pow(2)).mean()
            else:
                value_loss = (returns - values).pow(2).mean()
            entropy_mean = entropy.mean()
            loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy_mean

        self.optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
        torch.nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()
        self._sums += torch.stack([value_loss, surrogate_loss, entropy_mean]).detach().float()

    def _mini_batch_indices(self):
        indices = getattr(self.storage, "mini_batch_indices", None) or default_mini_batch_indices(self.storage)
        return indices(self.num_mini_batches, self.num_learning_epochs)

    def _graph_sources_key(self) -> tuple:
        """What the captured graph depends on besides tensor values: the storage it gathers from, which
        parameters take gradients (a graph captured with a frozen actor never updates it, even after the
        actor is unfrozen: the residual stage's critic warm-up) and the learning-rate schedule (branched on
        in Python while capturing)."""
        src = self._sources()
        tensors = [*src["observations"].values(), src["actions"], src["values"], src["returns"],
                   src["old_log_prob"], *src["old_params"]]
        trainable = tuple(p.requires_grad for model in (self.actor, self.critic) for p in model.parameters())
        return tuple(t.data_ptr() for t in tensors), trainable, self.schedule, self.desired_kl

    def _graphed_step(self, src: dict, idx: torch.Tensor, warm: list) -> None:
        """Replay the captured mini-batch step on `idx`; capture it first when needed (after warm-up)."""
        if self._graph is not None:
            self._graph_idx.copy_(idx)
            self._graph.replay()
            return
        if len(warm) < WARMUP_MINI_BATCHES:  # eager, on a side stream, as PyTorch's capture recipe asks
            side = warm[0] if warm else torch.cuda.Stream()
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side):
                self._mini_batch_step(src, idx)
            torch.cuda.current_stream().wait_stream(side)
            warm.append(side)
            return
        # the graph gathers from its own advantages buffer (rsl-rl assigns a new tensor every iteration)
        self._graph_adv = src["advantages"].clone()
        self._graph_idx = idx.clone()
        graph_src = {**src, "advantages": self._graph_adv}
        graph = torch.cuda.CUDAGraph()
        self.optimizer.zero_grad(set_to_none=True)  # the graph allocates (and then overwrites) the gradients
        try:
            with torch.cuda.graph(graph):
                self._mini_batch_step(graph_src, self._graph_idx)
        except RuntimeError as err:  # a model that reads the host: keep the eager update
            warnings.warn(f"SyncFreePPO: CUDA graph capture of the PPO mini-batch failed ({err}); "
                          "the update runs eagerly", stacklevel=2)
            self.graph_update = False
            self.optimizer.zero_grad(set_to_none=True)
            self._mini_batch_step(src, idx)
            return
        self._graph, self._graph_key = graph, self._graph_sources_key()
        self._pinned = {(m, name): b for model in (self.actor, self.critic) for m in model.modules()
                        for name, b in m._buffers.items() if b is not None}
        graph.replay()  # the capture recorded this mini-batch without running it

    def _pin_buffers(self) -> None:
        """Buffers a module reassigned since the capture (rsl-rl's normaliser `_std`) go back into the tensors
        the graph reads."""
        for (module, name), tensor in self._pinned.items():
            current = module._buffers.get(name)
            if current is not tensor:
                tensor.copy_(current)
                module._buffers[name] = tensor

    def update(self) -> dict[str, float]:
        if not self.sync_free:
            return super().update()
        self._sums.zero_()
        src = self._sources()
        graphed = self.graph_update
        if graphed and self._graph is not None:
            if self._graph_key != self._graph_sources_key():
                self._graph = None  # the storage, the trainable parameters or the schedule changed: capture again
            else:
                self._graph_adv.copy_(src["advantages"])
        warm: list = []
        for idx in self._mini_batch_indices():
            if graphed and self.graph_update:
                self._graphed_step(src, idx, warm)
            else:
                self._mini_batch_step(src, idx)

        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)
        if self._graph is not None:
            self._pin_buffers()
        num_updates = self.num_learning_epochs * self.num_mini_batches
        *means, lr = torch.cat([self._sums / num_updates, self._lr.reshape(1)]).tolist()  # the one host read
        self.learning_rate = lr
        self.storage.clear()
        return dict(zip(("value", "surrogate", "entropy"), means))

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """rsl-rl's load; a loaded optimizer state (also one saved by rsl-rl's own PPO) goes back onto the
        fused Adam with the device learning rate."""
        out = super().load(loaded_dict, load_cfg, strict)
        if self.sync_free:
            self._lr.fill_(float(self.learning_rate))
            self.learning_rate = float(self.learning_rate)
            self._graph = None  # the loaded optimizer state lives in new tensors: capture again
            for group in self.optimizer.param_groups:
                group.update(lr=self._lr, fused=True, foreach=None, capturable=self.graph_update)
                for p in group["params"]:
                    state = self.optimizer.state.get(p, {})
                    if "step" in state:  # fused Adam keeps its step count on the parameter's device
                        state["step"] = state["step"].to(device=p.device, dtype=torch.float32)
        return out
