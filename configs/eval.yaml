# python -m omnixtreme.eval checkpoint=<run dir | model_N.pt | expert .safetensors | folder of experts> [motion=<clip or folder>] [key=value ...]
# OmniXtreme App. H: clips cut into windows, num_rollouts rollouts per window with training noise and DR on.
defaults:                  # unset = the policy's own DR preset and actuator model (its train config)
  - dr: null               # dr=none | moderate | aggressive (configs/dr/)
  - actuator: null         # actuator=ideal_pd | envelope | delayed (configs/actuator/): e.g. every row of Tab. IV under the envelope
  - _self_

checkpoint: ???            # rsl-rl run folder (latest model_<it>.pt), a model_<it>.pt, an exported .safetensors, or a folder of them (each on its own clip)
motion: null               # clip file or folder (synthetic clips under data/motions/synthetic/ are generated on demand); null = the clips the policy was trained on
ground_motion: null        # true / false: ground the clips or not (null = as the policy was trained; configs without the key: true)
policy: auto               # loader: auto | rsl_rl_expert | exported_expert | pkg.module:Class (omnixtreme.policies)
device: cpu                # cpu | cuda | cuda:N
num_rollouts: 10           # rollouts per window (parallel worlds)
window_s: 10.0             # window length [s]
min_window_s: 1.0          # drop a clip's trailing window shorter than this (unless it is the only one)
obs_noise: true            # training observation noise
terminations: true         # early terminations (success = time-out); false runs every window to its end
seed: 0
max_worlds: 4096           # worlds at once; more rollouts run in batches
exbody2_metrics: false     # also report ExBody2's E_vel, MPKPE, per-joint errors, upper/lower body
out: outputs/eval/${stem:${checkpoint}}_${stem:${motion}}   # eval.json + eval.md (and Hydra's .hydra/) go here
video: false               # also render one rollout beside its reference (MuJoCo offscreen, needs EGL/OSMesa)
video_clip: 0              # clip name or index for the video
video_window: 0            # window index within that clip
video_width: 640
video_height: 360

hydra:
  run:
    dir: ${out}
  job:
    chdir: false
