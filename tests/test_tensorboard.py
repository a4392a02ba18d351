"""ihac train --tensorboard: CleanRL-style scalars read back from the event files; without
the extra, one line naming it."""

import builtins

from typer.testing import CliRunner

from ihac_cli.cli import app

runner = CliRunner()
ARGS = ["train", "--env", "SDK", "--method", "ihac", "--llm", "oracle", "--iterations", "4", "--num-envs", "2",
        "--quiet", "--set", "trajectories_per_iteration=2", "--set", "eval_every=2", "--set", "eval_episodes=1",
        "--set", "final_eval_episodes=2", "--set", "pretrain_fraction=0.5"]


def test_scalars_are_written_and_read_back(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    result = runner.invoke(app, [*ARGS, "--runs-dir", str(tmp_path), "--tensorboard"])
    assert result.exit_code == 0, result.output
    acc = EventAccumulator(str(tmp_path / "SimpleDoorKey-ihac-seed0" / "tensorboard"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"charts/episodic_return", "losses/policy_loss", "losses/il_policy_kl", "llm/requests",
            "llm/billed_tokens", "eval/success_rate"} <= tags
    assert len(acc.Scalars("llm/requests")) == 4 and len(acc.Scalars("eval/success_rate")) == 2
    steps = [e.step for e in acc.Scalars("llm/requests")]
    assert steps == sorted(steps) and steps[0] > 0  # x-axis: env steps


def test_without_the_extra_the_flag_is_one_line(tmp_path, monkeypatch):
    real = builtins.__import__

    def no_tensorboard(name, globals=None, locals=None, fromlist=(), level=0):
        if level == 0 and (name == "tensorboard" or name.startswith("tensorboard.")):
            raise ImportError(name)
        return real(name, globals, locals, fromlist, level)

    monkeypatch.setattr(builtins, "__import__", no_tensorboard)
    result = runner.invoke(app, [*ARGS, "--runs-dir", str(tmp_path), "--tensorboard"])
    assert result.exit_code == 2 and "pip install 'ihac-cli[tensorboard]'" in result.output
    assert not any(tmp_path.iterdir())
