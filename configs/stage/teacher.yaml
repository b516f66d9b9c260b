# ExBody2 teacher: PPO on the privileged `teacher` group (omnixtreme/stages/teacher.py), MLP [512, 256, 128].
name: teacher
actor_group: teacher      # observation group of the actor (privileged)
critic_group: teacher     # ... and of the critic
max_iterations: 5
max_minutes: null         # wall-clock training budget [min]: stop (and checkpoint) once it is used up; null = none
num_steps_per_env: 24
save_interval: 50
policy_hidden_dims: [512, 256, 128]
critic_hidden_dims: [512, 256, 128]
activation: elu
sync_free_update: true    # omnixtreme/algorithms/ppo.py: rsl-rl's PPO update without host reads per mini-batch; false = rsl-rl's own
cuda_graph_update: true   # SyncFreePPO on CUDA: each PPO mini-batch step replayed as one captured CUDA graph
init_noise_std: 0.5       # as the experts (configs/stage/expert.yaml): std 1.0 learned to end episodes on the H100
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
