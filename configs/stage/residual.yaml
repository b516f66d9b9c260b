# @package _global_
# Stage 3: actuation-aware residual PPO on a frozen flow student (issue 6; fields: omnixtreme/stages/residual.py).
#   python -m omnixtreme.train stage=residual base=<flow student run | student_<it>.pt> motion=<clips>
# The package is global so that `base=` is a top-level key; the run folder is ${output_root}/${run_name}.
base: null                 # flow student checkpoint (file or run folder); relative = project root
stage:
  name: residual
  size: default            # default (actor [1024, 512, 256, 128, 64]) | tiny (CPU tests: [32, 32])
  max_iterations: 5
  max_minutes: null        # wall-clock training budget [min]: stop (and checkpoint) once it is used up; null = none
  critic_warmup_iterations: 2   # PPO iterations that train only the critic (actor frozen) before actor updates
  num_steps_per_env: 24
  save_interval: 50
  critic_hidden_dims: [512, 256, 128]
  activation: elu
  sync_free_update: true    # omnixtreme/algorithms/ppo.py: rsl-rl's PPO update without host reads per mini-batch; false = rsl-rl's own
  cuda_graph_update: true   # SyncFreePPO on CUDA: each PPO mini-batch step replayed as one captured CUDA graph
  init_noise_std: 0.05     # residual exploration std (actions are offsets on top of the base)
  output_init_std: 1.0e-3  # std of the actor's output-layer weights at init (bias 0): a_res ~ 0
  # ablation switches (OmniXtreme Tab. IV)
  motor_constraints: true  # true: actuator=envelope (torque-speed envelope + friction); false: ideal_pd
  aggressive_dr: true      # true: dr=aggressive (Tab. I right column); false: the run's dr= preset
  power_penalty: true      # knee power-safe penalty r = -10 sum_knees (max(0, -tau qd - 150) / 500)^2
  power_penalty_weight: -10.0
  termination_scale: 1.5   # multiplies the env's termination thresholds
  seed_offset: 0           # added to the top-level seed for the base's sampling noise
  ppo:
    clip_param: 0.2
    entropy_coef: 0.0
    value_loss_coef: 1.0
    gamma: 0.99
    lam: 0.95
    desired_kl: 0.01
    learning_rate: 1.0e-4
    schedule: adaptive
    num_learning_epochs: 5
    num_mini_batches: 4
    max_grad_norm: 1.0
