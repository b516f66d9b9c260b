# @package _global_
# Stage 2: DAgger distillation of exported experts into one student (issue 5; fields: omnixtreme/stages/distill.py).
#   python -m omnixtreme.train stage=distill experts=<dir of *.safetensors + .json> [run_name=distill_<name>]
# The package is global so that `experts=` is a top-level key; the run folder is ${output_root}/${run_name}.
experts: null              # folder of exported experts (outputs/<expert run>/experts); relative = project root
stage:
  name: distill
  student: flow            # flow (transformer flow matching) | mlp (baseline [1024, 1024, 512], MSE)
  size: default            # default (~16 M flow / 3.1 M mlp) | tiny (CPU tests)
  model: {}                # overrides of FlowConfig / MLPStudentConfig fields, e.g. {depth: 4, heads: 8}
  max_iterations: 5
  max_minutes: null        # wall-clock training budget [min]: stop (and checkpoint) once it is used up; null = none
  num_steps_per_env: 24    # control steps per world per iteration (= labelled pairs per world)
  gradient_steps: 16       # optimizer steps per iteration
  batch_size: 1024
  learning_rate: 3.0e-4
  weight_decay: 0.0
  max_grad_norm: 1.0
  buffer_size: 200000      # ring buffer of (obs, expert action) pairs on the device
  buffer_dtype: float32    # float32 | float16 | bfloat16 (observations only)
  beta_start: 1.0          # P(execute the expert's action) at iteration 0 ...
  beta_end: 0.0            # ... decaying linearly to this ...
  beta_decay_iterations: 3 # ... over this many iterations
  obs_noise_scale: null    # null = the DR preset's (the experts' training noise); a number overrides it
  save_interval: 50
  seed_offset: 0           # added to the top-level seed for the student's init and sampling
  mixed_precision: false   # bf16 autocast of the student's forward (rollout + gradient steps); weights stay fp32
