# python -m omnixtreme.train stage=expert|distill|residual [key=value ...]   (Hydra; --multirun for sweeps)
defaults:
  - stage: expert
  - actuator: ideal_pd
  - dr: moderate
  - sim: default
  - reward: beyondmimic     # reward=exbody2: ExBody2's decoupled rewards (configs/reward/)
  - _self_

robot: unitree_g1          # folder under robots/ or path to a robot yaml
motion: data/motions/synthetic/squat.csv   # clip file or folder (CSV + index.csv, or npz); synthetic clips are generated on demand
ground_motion: true        # shift each clip vertically so its feet stand on the floor (omnixtreme/motion/library.py)
device: cpu                # cpu | cuda | cuda:N
num_envs: 8                # worlds
seed: 0
matmul_precision: high     # torch.set_float32_matmul_precision: high = TF32 tensor cores for fp32 matmuls on CUDA (PPO
                           # and DAgger updates), highest = exact fp32 (the default of plain PyTorch); no effect on the CPU
resume: false              # continue from the last checkpoint in the run directory
run_name: ${stage.name}_${stem:${oc.select:experts,${motion}}}   # run directory = ${output_root}/${run_name}; resume looks there
output_root: outputs

hydra:
  run:
    dir: ${output_root}/${run_name}
  sweep:
    dir: multirun/${run_name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${run_name}
  job:
    chdir: false
