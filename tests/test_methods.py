"""Every method and variant trains through the real trainer; the ledger shows who asked."""

import csv
import json

import pytest
import torch
from typer.testing import CliRunner

from ihac_cli.algos.ppo import PPO
from ihac_cli.cli import app
from ihac_cli.config import resolve_config
from ihac_cli.envs import get_task, task_names
from ihac_cli.trainer import TIMING_COLUMNS

runner = CliRunner()
TINY = ["--num-envs", "2", "--quiet", "--set", "trajectories_per_iteration=2", "--set", "eval_every=100",
        "--set", "eval_episodes=1", "--set", "final_eval_episodes=2"]


def _train(tmp_path, name, *args):
    result = runner.invoke(app, ["train", "--runs-dir", str(tmp_path), "--run-name", name, *TINY, *args])
    assert result.exit_code == 0, result.output
    run = tmp_path / name
    with (run / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return run, rows


@pytest.mark.parametrize("task", task_names())
@pytest.mark.parametrize("method", ["ppo", "ihac", "llm4teach", "llmxhrl"])
def test_every_method_runs_two_iterations_on_every_task(tmp_path, task, method):
    # Crafter's preset collects 8 x 512 steps an iteration; a few steps are enough here.
    short = ["--set", "steps_per_iteration=16"] if get_task(task).family == "crafter" else []
    run, rows = _train(tmp_path, "r", "--env", task, "--method", method, "--iterations", "2", "--llm", "oracle",
                       "--set", "pretrain_fraction=0.5", *short)
    assert len(rows) == 2 and json.loads((run / "result.json").read_text())["status"] == "finished"
    asked = [int(r["llm_requests"]) for r in rows]
    if method == "ppo":
        assert asked == [0, 0]
    elif method == "ihac":
        assert [r["phase"] for r in rows] == ["il", "rl"] and asked[0] > 0 and asked[1] == 0
    else:
        assert all(a > 0 for a in asked) and {r["phase"] for r in rows} == {"rl"}


def test_eval_loads_an_ihac_run_with_its_q_critic(tmp_path):
    run, _ = _train(tmp_path, "q", "--env", "SDK", "--method", "ihac", "--iterations", "2", "--llm", "oracle",
                    "--set", "pretrain_fraction=0.5")
    result = runner.invoke(app, ["eval", str(run), "--episodes", "2", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["episodes"] == 2


def test_ihac_phase_two_sends_no_llm_request_with_the_local_model(tmp_path):
    run, rows = _train(tmp_path, "local", "--env", "KIB", "--method", "ihac", "--iterations", "3",
                       "--llm-cache", str(tmp_path / "cache"), "--set", "pretrain_fraction=0.34")
    assert [r["phase"] for r in rows] == ["il", "il", "rl"]
    assert int(rows[0]["llm_requests"]) > 0 and int(rows[0]["llm_billed_tokens"]) > 0
    assert int(rows[2]["llm_requests"]) == 0 and int(rows[2]["llm_cache_hits"]) == 0
    assert int(rows[2]["llm_requested_tokens"]) == 0
    result = json.loads((run / "result.json").read_text())
    assert result["teacher"].startswith("local:SmolLM2") and result["phase_switch_iteration"] == 2
    assert result["llm"]["billed_tokens"] == sum(int(r["llm_billed_tokens"]) for r in rows)


def _weights(run):
    return torch.load(run / "checkpoints/latest.pt", weights_only=False)["algo"]["net"]


def _rows(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def test_full_variant_is_ihac_bit_for_bit(tmp_path):
    args = ["--env", "SDK", "--iterations", "3", "--llm", "oracle", "--set", "pretrain_fraction=0.5"]
    a, rows_a = _train(tmp_path, "ihac", "--method", "ihac", *args)
    b, rows_b = _train(tmp_path, "tv", "--variant", "NP+NS+IL+TV", *args)
    assert _rows(rows_a) == _rows(rows_b)
    wa, wb = _weights(a), _weights(b)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_ihac_plus_is_ihac_with_the_anchor_kl_bit_for_bit(tmp_path):
    args = ["--env", "SDK", "--iterations", "4", "--llm", "oracle", "--set", "pretrain_fraction=0.5"]
    a, rows_a = _train(tmp_path, "plus", "--method", "ihac+", *args)
    b, rows_b = _train(tmp_path, "anchored", "--method", "ihac", *args, "--set", "anchor_kl_coef=1",
                       "--set", "anchor_kl_iterations=2")
    assert _rows(rows_a) == _rows(rows_b) and any(r["anchor_kl"] for r in rows_a)
    wa, wb = _weights(a), _weights(b)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_ihac_plus_defaults_follow_phase_one_and_yield_to_set():
    cfg = resolve_config(env="SDK", method="ihac+", iterations=5000)
    assert (cfg.anchor_kl_coef, cfg.anchor_kl_iterations, cfg.il_iterations()) == (1.0, 500, 500)
    assert cfg.switches == resolve_config(env="SDK", method="ihac").switches
    assert resolve_config(env="SDK", method="ihac+", anchor_kl_coef=0.5).anchor_kl_coef == 0.5
    assert resolve_config(env="SDK", method="ihac").anchor_kl_coef == 0.0


def test_policy_only_il_leaves_the_critic_untrained_in_phase_one(tmp_path):
    args = ["--env", "SDK", "--iterations", "2", "--llm", "oracle", "--set", "pretrain_fraction=0.99"]
    initial = PPO(resolve_config(env="SDK", method="ihac", num_envs=2), (10, 10, 4), 6, 150).net.state_dict()
    il, _ = _train(tmp_path, "il", "--variant", "NP+NS+IL", *args)
    tv, _ = _train(tmp_path, "tv", "--variant", "NP+NS+IL+TV", *args)
    w_il, w_tv = _weights(il), _weights(tv)
    critic = [k for k in initial if k.startswith("critic")]
    actor = [k for k in initial if k.startswith("actor")]
    assert all(torch.equal(w_il[k], initial[k]) for k in critic)
    assert not all(torch.equal(w_il[k], initial[k]) for k in actor)
    assert not all(torch.equal(w_tv[k], initial[k]) for k in critic)


@pytest.mark.parametrize("variant,prompt,sampling,il,critic", [
    ("Base", "baseline", "fixed", "off", "v"),
    ("NP", "ihac", "fixed", "off", "v"),
    ("NP+NS", "ihac", "annealed", "off", "v"),
    ("NP+NS+IL", "ihac", "annealed", "policy", "q"),
    ("NP+NS+IL+TV", "ihac", "annealed", "policy+value", "q"),
])
def test_variant_switches_are_the_papers_components(variant, prompt, sampling, il, critic):
    sw = resolve_config(method="ihac", variant=variant).switches
    assert (sw.prompt, sw.sampling, sw.il, sw.critic, sw.llm) == (prompt, sampling, il, critic, True)
    assert resolve_config(method="ihac", variant="Base").switches == resolve_config(method="llmxhrl").switches


def test_annealed_sampling_without_il_asks_the_teacher_all_run(tmp_path):
    _, rows = _train(tmp_path, "nsn", "--env", "SDK", "--variant", "NP+NS", "--iterations", "2", "--llm", "oracle",
                     "--set", "lambda_interval=1", "--set", "lambda_decay=0.5")
    assert [r["phase"] for r in rows] == ["rl", "rl"] and [float(r["lambda"]) for r in rows] == [1.0, 0.5]
    assert all(int(r["llm_requests"]) > 0 for r in rows)


@pytest.mark.parametrize("args,needle", [
    (["--method", "nope"], "unknown method"),
    (["--method", "ppo", "--variant", "NP"], "does not apply to --method ppo"),
    (["--variant", "NP+XX"], "unknown variant"),
    (["--method", "ihac", "--set", "pretrain_fraction=1.2"], "must be in (0, 1)"),
    (["--method", "ihac", "--set", "pretrain_fraction=0"], "must be in (0, 1)"),
])
def test_bad_method_input_is_a_one_line_error(tmp_path, args, needle):
    result = runner.invoke(app, ["train", "--runs-dir", str(tmp_path), *args])
    assert result.exit_code == 2 and needle in result.output and len(result.output.strip().splitlines()) == 1
