import os

import pytest

# Small MLPs and 2-core CI machines: keep torch from oversubscribing.
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture
def tiny_train_args():
    """CLI arguments for a training run that takes about a second."""
    return ["--iterations", "3", "--num-envs", "2", "--quiet",
            "--set", "trajectories_per_iteration=2", "--set", "eval_every=2", "--set", "eval_episodes=2",
            "--set", "checkpoint_every=1", "--set", "final_eval_episodes=3"]
