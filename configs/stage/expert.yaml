# Stage 1: one PPO expert per motion (BeyondMimic rewards), rsl-rl OnPolicyRunner.
name: expert
batched: false            # true: one expert per clip of `motion` (a folder) in one process, disjoint world groups
per_expert_std: true      # batched: one action-noise std per expert (num_envs divisible by the clip count); false: shared
max_iterations: 5
max_minutes: null         # wall-clock training budget [min] of this process (resume=true gets a new one): stop and checkpoint; null = none
num_steps_per_env: 24
save_interval: 50
policy_hidden_dims: [512, 256, 128]
critic_hidden_dims: [512, 256, 128]
activation: elu
sync_free_update: true    # omnixtreme/algorithms/ppo.py: rsl-rl's PPO update without host reads per mini-batch; false = rsl-rl's own
cuda_graph_update: true   # SyncFreePPO on CUDA: each PPO mini-batch step replayed as one captured CUDA graph
torch_compile_mode: null  # rsl-rl's torch.compile of actor and critic ("default" | "max-autotune-no-cudagraphs"); null = eager
init_noise_std: 0.5       # BeyondMimic: 1.0. On an H100, 8 batched experts at 1.0 learned to end episodes (mean
                          # length 20 -> 6 steps in 2 min: the action-rate penalty of std-1 noise outweighs tracking);
                          # at 0.5 it never fell below 19 and the eval error after ~9 min was 76 mm vs 101 mm at 5 min
ppo:
  clip_param: 0.2
  entropy_coef: 0.005
  value_loss_coef: 1.0
  gamma: 0.99
  lam: 0.95
  desired_kl: 0.01
  learning_rate: 1.0e-3
  schedule: adaptive
  num_learning_epochs: 5
  num_mini_batches: 4
  max_grad_norm: 1.0
