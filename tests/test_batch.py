"""Seeds trained together (``--batch-seeds``): each seed's run is the same bit for bit in any
batch or alone with the batched computations, equals ``ihac train``'s up to float summation
order, resumes exactly after an interruption (together or alone), and sweeps write one run
directory per seed; settings that cannot be batched are refused in one line."""

import csv
import dataclasses
import json
import time

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from ihac_cli import rundir
from ihac_cli.algos.ppo import PPO, ActRequest
from ihac_cli.algos.stacked import StackedActor
from ihac_cli.batch import BatchFailure, check_one_setting, train_together
from ihac_cli.cli import app
from ihac_cli.config import resolve_config
from ihac_cli.envs import get_task
from ihac_cli.errors import UserError
from ihac_cli.runstate import obs_shape
from ihac_cli.trainer import TIMING_COLUMNS, train

runner = CliRunner()
#: What only the actions taken decide (metrics.csv).
ACTION_COLUMNS = ("env_steps", "episodes", "mean_length", "mean_return", "success_rate")
SMALL = dict(num_envs=4, trajectories_per_iteration=6, eval_every=3, eval_episodes=4, final_eval_episodes=10,
             checkpoint_every=1)


def _cfgs(method, seeds, iterations=6, **extra):
    return [resolve_config(env="SimpleDoorKey", method=method, iterations=iterations, seed=s, llm_backend="oracle",
                           **SMALL, **extra) for s in seeds]


def _rows(path):
    with path.open() as fh:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(fh)]


def _actions(path):
    return [{k: row[k] for k in ACTION_COLUMNS} for row in _rows(path)]


def test_stacked_acting_draws_what_each_network_draws_alone():
    task = get_task("SimpleDoorKey")
    shape = obs_shape(task)
    algos = [PPO(cfg, shape, task.n_actions, task.max_steps) for cfg in _cfgs("ihac", [0, 1, 2])]
    twins = [PPO(cfg, shape, task.n_actions, task.max_steps) for cfg in _cfgs("ihac", [0, 1, 2])]
    env = task.make_env()
    rng = np.random.default_rng(0)
    actor = StackedActor()
    for step in range(20):
        requests = []
        for k, algo in enumerate(algos):
            obs = np.stack([env.reset(seed=int(rng.integers(1 << 30)))[0] for _ in range(4)])
            llm = torch.softmax(torch.from_numpy(rng.normal(size=(4, task.n_actions)).astype(np.float32)), -1)
            lam = [0.0, 0.5, torch.tensor([[1.0], [0.0], [1.0], [0.0]])][k]  # alone, a mixture, handing over
            requests.append(ActRequest(algo, obs, llm, lam, step == 0))
        together = actor.act(requests)
        for r, twin, got in zip(requests, twins, together, strict=True):
            want = twin.act(r.obs, r.llm_probs, r.lam)
            assert torch.equal(got[0], want[0])  # the same actions from the same draws
            assert torch.equal(got[4], want[4])  # the same encodings
            for a, b in zip(got[1:4], want[1:4], strict=True):
                torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)  # up to summation order


def test_stacked_weights_follow_a_network_changed_between_rollouts():
    task = get_task("SimpleDoorKey")
    shape = obs_shape(task)
    algos = [PPO(cfg, shape, task.n_actions, task.max_steps) for cfg in _cfgs("ppo", [0, 1])]
    twin = PPO(_cfgs("ppo", [1])[0], shape, task.n_actions, task.max_steps)
    obs = np.stack([task.make_env().reset(seed=i)[0] for i in range(4)])
    actor = StackedActor()
    actor.act([ActRequest(a, obs, None, 0.0, True) for a in algos])
    twin.act(obs)
    with torch.no_grad():  # as an optimizer step changes them: in place (fused Adam moves no version counter)
        for net in (algos[1].net, twin.net):
            for p in net.parameters():
                p.mul_(-1.0)
    got = actor.act([ActRequest(a, obs, None, 0.0, True) for a in algos])[1]
    want = twin.act(obs)
    assert torch.equal(got[0], want[0])
    torch.testing.assert_close(got[3], want[3], rtol=1e-5, atol=1e-6)


def test_stacked_weights_follow_a_change_first_seen_on_a_dense_step():
    """A rollout whose first step is answered alone (inputs too dense to select columns) must
    not leave the stacked weights of before the update for its next steps."""
    task = get_task("SimpleDoorKey")
    shape = obs_shape(task)
    cfgs = [resolve_config(env="SimpleDoorKey", method="ppo", seed=s, encoder="flat", **SMALL) for s in (0, 1)]
    algos = [PPO(c, shape, task.n_actions, task.max_steps) for c in cfgs]
    twin = PPO(cfgs[1], shape, task.n_actions, task.max_steps)
    env = task.make_env()
    sparse = np.stack([env.reset(seed=i)[0] for i in range(4)])
    dense = np.random.default_rng(0).integers(1, 5, size=sparse.shape).astype(np.uint8)
    actor = StackedActor()
    actor.act([ActRequest(a, sparse, None, 0.0, True) for a in algos])
    twin.act(sparse)  # the same draws of its generator
    with torch.no_grad():
        for net in (algos[1].net, twin.net):
            for p in net.parameters():
                p.mul_(-1.0)
    actor.act([ActRequest(a, dense, None, 0.0, True) for a in algos])  # a new rollout, its first step dense
    twin.act(dense)
    got = actor.act([ActRequest(a, sparse, None, 0.0, False) for a in algos])[1]
    want = twin.act(sparse)
    assert torch.equal(got[0], want[0])
    torch.testing.assert_close(got[3], want[3], rtol=1e-5, atol=1e-6)


def test_a_seeds_products_do_not_depend_on_its_batch_mates():
    """Seed 0's products alone, beside one mate, beside two with other inputs (other padded
    column lengths, so other groups): the same bits."""
    task = get_task("TwoDoorKey")
    shape = obs_shape(task)
    env = task.make_env()
    rng = np.random.default_rng(1)
    walk = []
    for k in range(3):  # mid-episode observations of random walks: many cells seen
        obs, _ = env.reset(seed=k)
        for _ in range(int(rng.integers(0, 60))):
            obs, *_ = env.step(int(rng.integers(task.n_actions)))
        walk.append(obs)
    batches = [np.stack([walk[(k + i) % 3] for i in range(8)]) for k in range(3)]
    cfgs = [resolve_config(env="TwoDoorKey", method="ihac", seed=s, llm_backend="oracle") for s in range(3)]
    outs = []
    for mates in ([], [1], [1, 2], [2, 1]):
        algos = [PPO(cfgs[i], shape, task.n_actions, task.max_steps) for i in [0, *mates]]
        requests = [ActRequest(a, batches[i], None, 0.0, True) for a, i in zip(algos, [0, *mates], strict=True)]
        with torch.inference_mode():
            enc = algos[0].net.encode(torch.from_numpy(np.concatenate([r.obs for r in requests])))
            actor = StackedActor()
            x, nonzero = actor._inputs(algos[0].net, enc, len(requests), 8)
            outs.append([t[0] for t in actor._forward(requests, enc, x, nonzero)])
    for other in outs[1:]:
        assert all(torch.equal(a, b) for a, b in zip(outs[0], other, strict=True))


@pytest.mark.parametrize("method", ["ppo", "ihac", pytest.param("jsrl", marks=pytest.mark.slow)])
def test_a_seed_trained_in_a_batch_equals_its_solo_run(tmp_path, method):
    """In a batch, a seed's run is the same bit for bit as alone with the batched computations
    (a batch of one), and as ``ihac train``'s (its network's own products) up to float
    summation order: the same actions over the first iterations, the final test within noise."""
    cfgs = _cfgs(method, [0, 1], iterations=5)
    solo = [train(c, rundir.create_run_dir(tmp_path / "solo", f"s{c.seed}", c), progress=False) for c in cfgs]
    one = [train_together([(c, rundir.create_run_dir(tmp_path / "one", f"s{c.seed}", c), False)], progress=False)[0]
           for c in cfgs]
    together = train_together([(c, rundir.create_run_dir(tmp_path / "batch", f"s{c.seed}", c), False) for c in cfgs],
                              progress=False)
    for cfg, alone, single, batched in zip(cfgs, solo, one, together, strict=True):
        a, o, b = (tmp_path / kind / f"s{cfg.seed}" for kind in ("solo", "one", "batch"))
        assert _rows(b / "metrics.csv") == _rows(o / "metrics.csv")
        assert _rows(b / "eval.csv") == _rows(o / "eval.csv")
        assert json.dumps(batched["final_test"]) == json.dumps(single["final_test"])  # NaN-safe
        assert _actions(b / "metrics.csv")[:3] == _actions(a / "metrics.csv")[:3]
        assert abs(batched["final_test"]["success_rate"] - alone["final_test"]["success_rate"]) <= 0.3
        assert batched["seed"] == cfg.seed and batched["iterations"] == cfg.iterations
        assert rundir.computation(b) == rundir.STACKED and rundir.computation(a) == "plain"


class _Stop(Exception):
    pass


def _fail_updates(monkeypatch, when):
    """Fault injection: a seed's update raises ``_Stop`` in the iteration ``when(cfg)`` names."""
    from ihac_cli.methods.base import Method

    update = Method.update

    def failing(self, algo, state, cfg, iteration, memory):
        if iteration == when(cfg):
            raise _Stop(f"seed {cfg.seed} broke")
        return (yield from update(self, algo, state, cfg, iteration, memory))

    monkeypatch.setattr(Method, "update", failing)
    return lambda: monkeypatch.setattr(Method, "update", update)


def _whole_and_cut(tmp_path, monkeypatch, cfgs, when):
    """The batch run through, and the same batch stopped where ``when`` says (both trained)."""
    whole = [(c, rundir.create_run_dir(tmp_path / "whole", f"s{c.seed}", c), False) for c in cfgs]
    train_together(whole, progress=False)
    cut = [(c, rundir.create_run_dir(tmp_path / "cut", f"s{c.seed}", c), False) for c in cfgs]
    restore = _fail_updates(monkeypatch, when)
    with pytest.raises(BatchFailure) as failed:
        train_together(cut, progress=False)
    restore()
    return whole, cut, failed.value


def test_a_batch_run_resumed_alone_goes_on_exactly(tmp_path, monkeypatch):
    whole, cut, _ = _whole_and_cut(tmp_path, monkeypatch, _cfgs("ppo", [0, 1], iterations=4), lambda cfg: 2)
    for cfg, run_dir, _ in cut:  # each alone now: with the batched computations it began with
        train(cfg, run_dir, resume=True, progress=False)
    for (_, a, _), (_, b, _) in zip(whole, cut, strict=True):
        assert _rows(b / "metrics.csv") == _rows(a / "metrics.csv")


def test_a_run_begun_alone_is_not_resumed_in_a_batch(tmp_path):
    cfgs = _cfgs("ppo", [0, 1], iterations=2)
    runs = [rundir.create_run_dir(tmp_path, f"s{c.seed}", c) for c in cfgs]
    train(dataclasses.replace(cfgs[0], iterations=1), runs[0], progress=False)  # a partial run made alone
    (runs[0] / rundir.RESULT).unlink()
    with pytest.raises(UserError, match="began alone"):
        train_together([(cfgs[0], runs[0], True), (cfgs[1], runs[1], False)], progress=False)


def test_the_runs_times_are_shares_of_the_batchs(tmp_path):
    cfgs = _cfgs("ppo", [0, 1], iterations=3)
    start = time.perf_counter()
    together = train_together([(c, rundir.create_run_dir(tmp_path, f"s{c.seed}", c), False) for c in cfgs],
                              progress=False)
    wall = time.perf_counter() - start
    assert all(r["train_time_s"] > 0 for r in together)
    assert sum(r["train_time_s"] for r in together) <= wall


def test_a_batch_interrupted_mid_run_resumes_exactly(tmp_path, monkeypatch):
    whole, cut, failed = _whole_and_cut(tmp_path, monkeypatch, _cfgs("ihac", [0, 1], iterations=6),
                                        lambda cfg: 2 if cfg.seed == 0 else 4)  # each seed dies elsewhere
    assert all(isinstance(e, _Stop) for e in failed.failures.values()) and len(failed.failures) == 2
    done = [int(_rows(d / "metrics.csv")[-1]["iteration"]) for _, d, _ in cut]
    assert done == [2, 4]  # the seeds stopped at different iterations
    train_together([(c, d, True) for c, d, _ in cut], progress=False)
    for (_, a, _), (_, b, _) in zip(whole, cut, strict=True):
        assert _rows(b / "metrics.csv") == _rows(a / "metrics.csv")
        assert _rows(b / "eval.csv") == _rows(a / "eval.csv")
        ra, rb = (json.loads((d / rundir.RESULT).read_text()) for d in (a, b))
        assert rb["final_test"] == ra["final_test"]


def test_a_failing_seed_does_not_stop_its_batch_mates(tmp_path, monkeypatch):
    cfgs = _cfgs("ppo", [0, 1], iterations=4)
    jobs = [(c, rundir.create_run_dir(tmp_path, f"s{c.seed}", c), False) for c in cfgs]
    restore = _fail_updates(monkeypatch, lambda cfg: 1 if cfg.seed == 1 else -1)
    with pytest.raises(BatchFailure, match="seed 1 broke") as failed:
        train_together(jobs, progress=False)
    restore()
    assert list(failed.value.failures) == [1]
    assert (jobs[0][1] / rundir.RESULT).exists() and not (jobs[1][1] / rundir.RESULT).exists()


def test_a_batch_holds_seeds_of_one_setting_only():
    a, b = _cfgs("ppo", [0, 1])
    check_one_setting([a, b])
    with pytest.raises(UserError, match="learning_rate"):
        check_one_setting([a, dataclasses.replace(b, learning_rate=0.0123)])
    with pytest.raises(UserError, match="same seed"):
        check_one_setting([a, a])
    with pytest.raises(UserError, match="one thread"):
        check_one_setting([dataclasses.replace(a, torch_threads=2), dataclasses.replace(b, torch_threads=2)])


def test_sweep_with_batch_seeds_writes_one_run_directory_per_seed(tmp_path):
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps({"base": {"env": "SimpleDoorKey", "iterations": 2, "llm_backend": "oracle", **SMALL},
                                "grid": {"method": ["ppo", "llm4teach"], "seed": [0, 1, 2]}}))
    result = runner.invoke(app, ["sweep", "--grid", str(grid), "--sweep-dir", str(tmp_path / "s"), "--batch-seeds", "2"])
    assert result.exit_code == 0, result.output
    assert "6 to run in 4 batches of seeds" in result.output
    runs = sorted(p.name for p in (tmp_path / "s").iterdir() if p.is_dir())
    assert len(runs) == 6 and all((tmp_path / "s" / r / rundir.RESULT).exists() for r in runs)
    for r in runs:
        cfg = json.loads((tmp_path / "s" / r / rundir.CONFIG).read_text())["config"]
        assert f"seed={cfg['seed']}" in r
    again = runner.invoke(app, ["sweep", "--grid", str(grid), "--sweep-dir", str(tmp_path / "s"), "--batch-seeds", "2"])
    assert again.exit_code == 0 and "6 finished, 0 to run" in again.output


def test_batch_seeds_refuses_a_network_with_encoder_weights(tmp_path):
    result = runner.invoke(app, ["sensitivity", "--env", "Monster", "--param", "p", "--values", "0.1", "--seeds", "0-1",
                                 "--llm", "oracle", "--runs-dir", str(tmp_path), "--batch-seeds", "2"])
    assert result.exit_code != 0
    assert "cannot stack Monster's network" in result.output and "Traceback" not in result.output
    assert not any(tmp_path.rglob("config.json"))


def test_a_run_naming_an_unknown_computation_is_refused_on_resume(tmp_path):
    cfg = _cfgs("ppo", [0], iterations=2)[0]
    run_dir = rundir.create_run_dir(tmp_path, "s0", cfg)
    train(dataclasses.replace(cfg, iterations=1), run_dir, progress=False)
    (run_dir / rundir.RESULT).unlink()
    data = json.loads((run_dir / rundir.CONFIG).read_text())
    (run_dir / rundir.CONFIG).write_text(json.dumps({**data, "computation": "fused"}))
    with pytest.raises(UserError, match="computation 'fused'"):
        train(cfg, run_dir, resume=True, progress=False)
    result = runner.invoke(app, ["train", "--resume", str(run_dir)])
    assert result.exit_code != 0 and "computation 'fused'" in result.output and "Traceback" not in result.output


def test_a_run_begun_with_the_retired_stacked_updates_is_refused_on_resume(tmp_path):
    """0.5.0's batched runs stacked their PPO steps too; going on with plain ones would round
    otherwise, so such a run is refused in one line (alone or in a batch), not resumed inexactly."""
    cfgs = _cfgs("ppo", [0, 1], iterations=2)
    runs = [rundir.create_run_dir(tmp_path, f"s{c.seed}", c) for c in cfgs]
    train_together([(dataclasses.replace(c, iterations=1), r, False) for c, r in zip(cfgs, runs, strict=True)],
                   progress=False)
    for run_dir in runs:
        (run_dir / rundir.RESULT).unlink()
        data = json.loads((run_dir / rundir.CONFIG).read_text())
        assert data["computation"] == rundir.STACKED
        (run_dir / rundir.CONFIG).write_text(json.dumps({**data, "computation": "stacked"}))
    with pytest.raises(UserError, match="0.5.0's batched PPO minibatch steps"):
        train_together([(c, r, True) for c, r in zip(cfgs, runs, strict=True)], progress=False)
    result = runner.invoke(app, ["train", "--resume", str(runs[0])])
    assert result.exit_code != 0 and "finish it with ihac 0.5.0" in result.output and "Traceback" not in result.output


def test_a_sweep_with_a_retired_partial_run_trains_the_others(tmp_path):
    """A partial run of 0.5.0's batched computation fails alone, in one line; its grid-mates
    still train in a batch."""
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps({"base": {"env": "SimpleDoorKey", "method": "ppo", "iterations": 2,
                                         "llm_backend": "oracle", **SMALL}, "grid": {"seed": [0, 1, 2]}}))
    sweep = ["sweep", "--grid", str(grid), "--sweep-dir", str(tmp_path / "s"), "--batch-seeds", "3"]
    assert runner.invoke(app, [*sweep, "--only", "seed=0"]).exit_code == 0
    old = tmp_path / "s" / "seed=0"
    (old / rundir.RESULT).unlink()
    data = json.loads((old / rundir.CONFIG).read_text())
    (old / rundir.CONFIG).write_text(json.dumps({**data, "computation": "stacked"}))
    result = runner.invoke(app, sweep)
    assert "0.5.0's batched PPO minibatch steps" in result.output and "Traceback" not in result.output
    assert all((tmp_path / "s" / f"seed={s}" / rundir.RESULT).exists() for s in (1, 2))
    assert not (old / rundir.RESULT).exists()


def test_an_unhashable_computation_is_a_one_line_error(tmp_path):
    cfg = _cfgs("ppo", [0], iterations=1)[0]
    run_dir = rundir.create_run_dir(tmp_path, "s0", cfg)
    data = json.loads((run_dir / rundir.CONFIG).read_text())
    (run_dir / rundir.CONFIG).write_text(json.dumps({**data, "computation": []}))
    with pytest.raises(UserError, match="names the computation"):
        rundir.computation(run_dir)


def test_a_batched_ablation_killed_by_sigkill_resumes_exactly_and_its_runs_evaluate_and_report(tmp_path):
    """`ablate --batch-seeds`, killed mid-batch with SIGKILL (no exception handler runs), then
    resumed: each seed's records equal an uninterrupted batch's, and `ihac eval` and `ihac
    report` read the runs as any others."""
    import os
    import signal
    import subprocess
    import sys

    def args(sweep_dir):
        return ["ablate", "--env", "SDK", "--variant", "Base", "--seeds", "0-1", "--batch-seeds", "2",
                "--sweep-dir", str(sweep_dir), "--iterations", "16", "--llm", "oracle", "--set", "num_envs=2",
                "--set", "trajectories_per_iteration=2", "--set", "eval_every=4", "--set", "eval_episodes=1",
                "--set", "checkpoint_every=2", "--set", "final_eval_episodes=3"]

    whole = runner.invoke(app, args(tmp_path / "whole"))
    assert whole.exit_code == 0, whole.output
    cut = tmp_path / "cut"
    proc = subprocess.Popen([sys.executable, "-m", "ihac_cli.cli", *args(cut)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    metrics = cut / "Base-seed1" / "metrics.csv"
    deadline = time.time() + 120
    while time.time() < deadline and not (metrics.exists() and len(metrics.read_text().splitlines()) > 6):
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not list(cut.rglob(rundir.RESULT)), "the batch finished before it was killed; the test proves nothing"
    again = runner.invoke(app, args(cut))
    assert again.exit_code == 0, again.output
    for seed in (0, 1):
        a, b = tmp_path / "whole" / f"Base-seed{seed}", cut / f"Base-seed{seed}"
        assert _rows(b / "metrics.csv") == _rows(a / "metrics.csv")
        assert _rows(b / "eval.csv") == _rows(a / "eval.csv")
        ra, rb = (json.loads((d / rundir.RESULT).read_text()) for d in (a, b))
        assert rb["final_test"] == ra["final_test"]
    evaluated = runner.invoke(app, ["eval", str(cut / "Base-seed1"), "--episodes", "2", "--json"])
    assert evaluated.exit_code == 0, evaluated.output
    assert json.loads(evaluated.output)["episodes"] == 2
    report = runner.invoke(app, ["report", "--runs", str(cut), "--out", str(tmp_path / "out")])
    assert report.exit_code == 0, report.output
    with (tmp_path / "out" / "ablation.csv").open() as fh:
        [row] = [r for r in csv.DictReader(fh)]
    assert row["seeds"] == "2", row
