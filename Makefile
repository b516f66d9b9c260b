# Torch goes in first: a bare `torch` requirement with nothing installed would pull a multi-GB CUDA build.
PY ?= python
TORCH ?= torch==2.13.0

.PHONY: install test demo bench gpu-pack gpu-snapshot clean

install:
	$(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e ".[test]"

test:
	$(PY) -m pytest tests --durations=15

demo:
	$(PY) -m omnixtreme.train stage=expert

bench:
	$(PY) -m omnixtreme.bench out=docs/results/bench_cpu.json

# Wheels for the CUDA host (no package index there): see README "GPU".
gpu-pack:
	../shared/gpu/pack.sh tensorboard==2.22.0 tensorboard-data-server==0.7.2 protobuf==7.37.0 absl-py==2.5.1 \
	  markdown==3.11.4 werkzeug tqdm==4.70.1 safetensors==0.8.0 pyyaml pytest==8.3.5 pluggy iniconfig packaging

# The committed tree as one compressed tar (git-ignored .gpuS/) for tools/gpu_pipeline.sh runs: the device copies
# the working tree, and a half-edited file there would spoil a scarce GPU call. The motions travel compressed in
# .gpuC/ (2.4 MB instead of 8.7). Carry budget (64 MiB with the tree): .gpuA + .gpuC, then .gpuD + .gpuS, then .gpuB.
gpu-snapshot:
	mkdir -p .gpuC .gpuS && rm -f .gpuC/src.tar
	git archive --format=tar HEAD | xz -T2 -6 > .gpuS/src.tar.xz
	[ -d shared_motions ] || cp -r ../shared/motions shared_motions
	tar cJf .gpuC/motions.tar.xz shared_motions && ls -la .gpuC .gpuS

clean:
	rm -rf outputs multirun data/cache .pytest_cache
