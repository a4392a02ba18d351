"""The ``ihac`` command line: one command per verb."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from . import rundir
from .config import METHODS, parse_overrides, resolve_config
from .envs import get_task
from .errors import UserError

try:  # typer >= 0.22 vendors its own click
    from typer._click import exceptions as click_exc
except ImportError:  # pragma: no cover - older typer uses click itself
    from click import exceptions as click_exc

app = typer.Typer(
    name="ihac",
    help="LLM-guided hierarchical RL experiments (IHAC and its baselines).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
out = Console()
err = Console(stderr=True)


def user_errors(fn: Callable) -> Callable:
    """Print a UserError as one line on stderr and exit 2: no traceback for user mistakes."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except UserError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None

    return wrapper


RunsDir = Annotated[Path, typer.Option("--runs-dir", envvar="IHAC_RUNS_DIR", help="Where run directories go.")]
Positive = functools.partial(typer.Option, min=1)


@app.command()
@user_errors
def train(
    env: Annotated[str | None, typer.Option("--env", "-e", help="Task: SimpleDoorKey, TwoDoorKey, KeyInBox, RandomBoxKey (or SDK/TDK/KIB/RBK) [default: SimpleDoorKey].")] = None,
    method: Annotated[str | None, typer.Option(help=f"Algorithm: {', '.join(METHODS)} [default: ppo].")] = None,
    seed: Annotated[int | None, typer.Option(min=0, help="Random seed; 0 is a seed like any other [default: 0].")] = None,
    iterations: Annotated[int | None, Positive(help="Training iterations [default: 200].")] = None,
    num_envs: Annotated[int | None, Positive("--num-envs", help="Parallel envs [default: 8].")] = None,
    runs_dir: RunsDir = Path("runs"),
    run_name: Annotated[str | None, typer.Option(help="Run directory name [default: ENV-METHOD-seedSEED].")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override any config field: --set learning_rate=3e-4 (repeatable).")] = None,
    resume: Annotated[Path | None, typer.Option(help="Continue the interrupted run in this directory.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Train an agent; writes config.json, metrics.csv, eval.csv, checkpoints and result.json."""
    from .trainer import train as run_training

    if resume is not None:
        named = {"env": env, "method": method, "seed": seed, "iterations": iterations, "num_envs": num_envs,
                 "run_name": run_name, "set": set_}
        given = [k for k, v in named.items() if v not in (None, [])]
        if given:
            raise UserError(f"--resume continues a run with its stored config; drop {', '.join('--' + g.replace('_', '-') for g in given)}")
        cfg = rundir.load_run_config(resume)
        if (resume / rundir.RESULT).exists():
            err.print(f"{resume} already finished; nothing to do")
            return
        run_dir = resume
    else:
        overrides = parse_overrides(set_ or [])
        cfg = resolve_config(env=env, method=method, seed=seed, iterations=iterations, num_envs=num_envs, **overrides)
        run_dir = rundir.create_run_dir(runs_dir, run_name or rundir.default_run_name(cfg), cfg)
    err.print(f"run directory: {run_dir}")
    result = run_training(cfg, run_dir, resume=resume is not None, progress=not quiet)
    final = result["final_eval"] or {}
    out.print(f"{cfg.env} {cfg.method} seed {cfg.seed}: {result['env_steps']:,} env steps, "
              f"final eval success {final.get('success_rate', float('nan')):.2f}, "
              f"avg steps {final.get('avg_steps', float('nan')):.1f}, avg return {final.get('avg_return', float('nan')):.3f}")


def _print_eval(title: str, stats: dict[str, Any], as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(stats, sort_keys=True))
        return
    table = Table(title=title)
    for col in ("episodes", "success rate", "avg steps", "avg return"):
        table.add_column(col, justify="right")
    table.add_row(str(stats["episodes"]), f"{stats['success_rate']:.3f}",
                  f"{stats['avg_steps']:.1f} ± {stats['std_steps']:.1f}",
                  f"{stats['avg_return']:.3f} ± {stats['std_return']:.3f}")
    out.print(table)


@app.command("eval")
@user_errors
def eval_(
    run_dir: Annotated[Path, typer.Argument(help="A run directory made by 'ihac train'.")],
    episodes: Annotated[int, Positive(help="Episodes to play.")] = 100,
    checkpoint: Annotated[str, typer.Option(help="Which checkpoint: best or latest.")] = "best",
    seed: Annotated[int | None, typer.Option(min=0, help="First episode seed [default: the run's eval seed].")] = None,
    deterministic: Annotated[bool, typer.Option(help="Argmax actions instead of sampling.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Evaluate a run's best or latest checkpoint on held-out seeds."""
    import torch

    from .algos.networks import ActorCritic
    from .evaluate import policy_chooser, run_episodes

    if checkpoint not in ("best", "latest"):
        raise UserError(f"--checkpoint must be 'best' or 'latest', got {checkpoint!r}")
    cfg = rundir.load_run_config(run_dir)
    path = run_dir / (rundir.BEST if checkpoint == "best" else rundir.LATEST)
    if not path.exists():
        raise UserError(f"{run_dir} has no {checkpoint} checkpoint yet; train longer or use --checkpoint "
                        f"{'latest' if checkpoint == 'best' else 'best'}")
    try:
        state = torch.load(path, weights_only=False)
    except Exception as exc:
        raise UserError(f"checkpoint {path} cannot be read ({exc.__class__.__name__})") from None
    net_state = state["net"] if "net" in state else state["algo"]["net"]
    task = get_task(cfg.env)
    probe = task.make_env()
    net = ActorCritic(probe.observation_space.shape, task.n_actions, cfg.hidden, cfg.encoder)
    probe.close()
    net.load_state_dict(net_state)
    stats = run_episodes(task, policy_chooser(net, deterministic, cfg.seed), episodes,
                         cfg.eval_seed if seed is None else seed)
    _print_eval(f"{cfg.env} {cfg.method} seed {cfg.seed} ({checkpoint} checkpoint)", {"episodes": episodes, **stats}, as_json)


@app.command()
@user_errors
def expert(
    env: Annotated[str, typer.Option("--env", "-e", help="Task name or abbreviation.")] = "SimpleDoorKey",
    episodes: Annotated[int, Positive(help="Episodes to play.")] = 200,
    seed: Annotated[int, typer.Option(min=0, help="First episode seed.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Play episodes with the expert choosing options and the ActionNet acting (the ideal teacher)."""
    from .evaluate import expert_chooser, run_episodes

    task = get_task(env)
    stats = run_episodes(task, expert_chooser(task), episodes, seed)
    _print_eval(f"{task.name}: expert options through the ActionNet", {"episodes": episodes, **stats}, as_json)


def main(argv: list[str] | None = None) -> int:
    """Console entry point: click's usage errors become one line too."""
    try:
        code = app(args=argv, standalone_mode=False, prog_name="ihac")
        return code if isinstance(code, int) else 0
    except click_exc.UsageError as exc:
        cmd = exc.ctx.command_path if exc.ctx else "ihac"
        typer.echo(f"error: {exc.format_message()} (see '{cmd} --help')", err=True)
        return 2
    except click_exc.Abort:
        typer.echo("aborted", err=True)
        return 130
    except click_exc.ClickException as exc:
        typer.echo(f"error: {exc.format_message()}", err=True)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(main())
