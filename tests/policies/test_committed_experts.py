"""The expert actors committed under data/experts/ load as policies (the distill stage's teachers, the CPU demo)
and say clearly where their clips are when those are not on this machine."""

from pathlib import Path

import pytest
import torch

from omnixtreme import PROJECT_ROOT
from omnixtreme.config import ConfigError
from omnixtreme.eval.runner import own_motion
from omnixtreme.policies import ExportedExpertPolicy

FOLDERS = sorted(p for p in (PROJECT_ROOT / "data" / "experts").glob("*") if p.is_dir())


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_committed_experts_load_and_act(folder):
    paths = sorted(folder.glob("*.safetensors"))
    assert paths, f"{folder}: no experts"
    assert sum(p.stat().st_size for p in paths) < 8 * 2**20  # issue 3: under 8 MB in all
    for path in paths:
        policy = ExportedExpertPolicy.from_checkpoint(path)
        meta = policy.meta
        assert meta["dtype"] == "float16" and meta["action_dim"] == 29 and meta["seed"] is not None
        assert Path(meta["motion"]).stem == path.stem  # one expert per clip, named after it
        obs = torch.randn(4, meta["obs_dim"])
        action = policy.actor(obs)
        assert action.shape == (4, 29) and torch.isfinite(action).all()
        # the two different inputs give different actions: the weights are not a constant stand-in
        assert not torch.allclose(action[0], action[1])


def test_missing_training_clip_names_the_clip():
    path = sorted(FOLDERS[0].glob("*.safetensors"))[0]
    policy = ExportedExpertPolicy.from_checkpoint(path)
    policy.meta = {**policy.meta}
    policy.train_config = {**(policy.train_config or {}), "motion": "nowhere/some_clip.csv"}
    with pytest.raises(ConfigError, match="trained on 'nowhere/some_clip.csv'.*give motion="):
        own_motion(policy)
