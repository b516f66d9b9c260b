"""rsl-rl's PPO with an update that never waits for the GPU.

rsl-rl's `PPO.update` reads three losses back to the host and compares the KL with the target on the host at
every mini-batch (5 epochs x 4 mini-batches: ~100 device synchronizes per update on an H100 profile of 8 batched
experts, tools/ppo_profile.py). Each read idles the GPU while Python launches the next mini-batch's kernels: the
update ran at 43 % GPU-busy. Here the adaptive learning rate is a device tensor that the fused Adam reads
directly, changed by the same rule with `torch.where`, and the losses are summed on the device and read once
per update. Rollout, returns, storage, checkpoints and every other method are rsl-rl's.

Configs that need the host anyway (multi-GPU all-reduce of the KL, RND, symmetry, recurrent models) run rsl-rl's
own update unchanged.
"""

from __future__ import annotations

import torch
from rsl_rl.algorithms import PPO

LR_MIN, LR_MAX, LR_FACTOR = 1e-5, 1e-2, 1.5
"""rsl-rl's adaptive schedule: lr / 1.5 above 2x the KL target, x 1.5 below half of it, within [1e-5, 1e-2]."""


def algorithm_class_name(stage) -> str:
    """rsl-rl `algorithm.class_name` of a stage config: this update unless `stage.sync_free_update` is false."""
    return "omnixtreme.algorithms.ppo:SyncFreePPO" if bool(stage.get("sync_free_update", True)) else "PPO"


class SyncFreePPO(PPO):
    """PPO (rsl-rl) whose single-process update has no host reads inside the mini-batch loop."""

    def __init__(self, *args, optimizer: str = "adam", **kwargs) -> None:
        super().__init__(*args, optimizer=optimizer, **kwargs)
        self.sync_free = (optimizer == "adam" and not self.is_multi_gpu and self.rnd is None
                          and self.symmetry is None and not (self.actor.is_recurrent or self.critic.is_recurrent))
        if self.sync_free:
            # fused Adam takes the learning rate as a device tensor (and is one kernel for all parameters)
            self._lr = torch.tensor(float(self.learning_rate), device=self.device)
            params = [p for group in self.optimizer.param_groups for p in group["params"]]
            self.optimizer = torch.optim.Adam(params, lr=self._lr, fused=True)

    def _adapt_learning_rate(self, kl_mean: torch.Tensor) -> None:
        """rsl-rl's KL rule on the device: the next optimizer step reads the new rate from `self._lr`."""
        lr = self._lr
        lower = torch.clamp(lr / LR_FACTOR, min=LR_MIN)
        higher = torch.clamp(lr * LR_FACTOR, max=LR_MAX)
        too_far = kl_mean > self.desired_kl * 2.0
        too_close = (kl_mean < self.desired_kl / 2.0) & (kl_mean > 0.0)
        lr.copy_(torch.where(too_far, lower, torch.where(too_close, higher, lr)))

    def update(self) -> dict[str, float]:
        if not self.sync_free:
            return super().update()
        adaptive = self.desired_kl is not None and self.schedule == "adaptive"
        sums = torch.zeros(3, device=self.device)  # value, surrogate, entropy
        generator = self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)
        for batch in generator:
            if self.normalize_advantage_per_mini_batch:
                with torch.no_grad():
                    batch.advantages = (batch.advantages - batch.advantages.mean()) / (batch.advantages.std() + 1e-8)
            with torch.amp.autocast(device_type=torch.device(self.device).type, enabled=self.use_mixed_precision,
                                    dtype=torch.bfloat16):
                self.actor(batch.observations, masks=batch.masks, hidden_state=batch.hidden_states[0],
                           stochastic_output=True)
                actions_log_prob = self.actor.get_output_log_prob(batch.actions)
                values = self.critic(batch.observations, masks=batch.masks, hidden_state=batch.hidden_states[1])
                entropy = self.actor.output_entropy
                if adaptive:
                    with torch.no_grad():
                        kl = self.actor.get_kl_divergence(batch.old_distribution_params,
                                                          self.actor.output_distribution_params)
                        self._adapt_learning_rate(torch.mean(kl))

                ratio = torch.exp(actions_log_prob - torch.squeeze(batch.old_actions_log_prob))
                advantages = torch.squeeze(batch.advantages)
                surrogate = -advantages * ratio
                surrogate_clipped = -advantages * torch.clamp(ratio, 1.0 - self.clip_param, 1.0 + self.clip_param)
                surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()
                if self.use_clipped_value_loss:
                    value_clipped = batch.values + (values - batch.values).clamp(-self.clip_param, self.clip_param)
                    value_loss = torch.max((values - batch.returns).pow(2), (value_clipped - batch.returns).pow(2)).mean()
                else:
                    value_loss = (batch.returns - values).pow(2).mean()
                entropy_mean = entropy.mean()
                loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy_mean

            self.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            torch.nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
            self.optimizer.step()
            sums += torch.stack([value_loss, surrogate_loss, entropy_mean]).detach().float()

        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)
        num_updates = self.num_learning_epochs * self.num_mini_batches
        *means, lr = torch.cat([sums / num_updates, self._lr.reshape(1)]).tolist()  # the update's one host read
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
            for group in self.optimizer.param_groups:
                group.update(lr=self._lr, fused=True, foreach=None, capturable=False)
                for p in group["params"]:
                    state = self.optimizer.state.get(p, {})
                    if "step" in state:  # fused Adam keeps its step count on the parameter's device
                        state["step"] = state["step"].to(device=p.device, dtype=torch.float32)
        return out
