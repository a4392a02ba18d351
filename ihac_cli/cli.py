"""The ``ihac`` command line: one command per verb."""

from __future__ import annotations

import functools
import os
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from . import PROGRAM, rundir
from .algos.teacher import NOISE_KINDS
from .config import LLM_BACKENDS, LLM_MODES, LLM_ON_MISS, TrainConfig, one_of, parse_overrides, resolve_config
from .envs import describe_tasks, family_defaults, get_task
from .errors import Interrupted, UserError, write_advice
from .llm.backends import ORACLE
from .llm.prompts import DEFAULT_STYLE
from .methods import default_method, method_names, proposed, variant_names
from .sweep import shipped_grids

try:  # typer >= 0.22 vendors its own click
    from typer._click import exceptions as click_exc
except ImportError:  # pragma: no cover - older typer uses click itself
    from click import exceptions as click_exc

app = typer.Typer(
    name=PROGRAM,
    help="LLM-guided hierarchical RL experiments (IHAC and its baselines).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts say "[default: ...]" literally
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


def _llm_backend_option(default_note: str = "") -> Any:
    """The one ``--llm`` option (alias ``--backend``, env IHAC_LLM) every command takes."""
    return typer.Option("--llm", "--backend", envvar="IHAC_LLM",
                        help=f"Teacher backend: {one_of(LLM_BACKENDS)}, or answers:FILE{default_note}.")


LLMBackend = Annotated[str, _llm_backend_option()]
LLMMode = Annotated[str, typer.Option("--llm-mode", envvar="IHAC_LLM_MODE", help=f"{one_of(LLM_MODES)}.")]
LLMModel = Annotated[str | None, typer.Option("--llm-model", envvar="IHAC_LLM_MODEL",
                                             help="local: HF model dir or .gguf [default: embedded SmolLM2-135M]; openai: model name.")]
LLMBaseURL = Annotated[str | None, typer.Option("--llm-base-url", envvar="IHAC_LLM_BASE_URL",
                                               help="OpenAI-compatible server, e.g. http://127.0.0.1:8000/v1.")]
LLMKey = Annotated[str | None, typer.Option("--llm-api-key", envvar="OPENAI_API_KEY", show_default=False,
                                           help="API key (never written to disk or logs).")]
LLMSamples = Annotated[int, typer.Option("--llm-samples", envvar="IHAC_LLM_SAMPLES", min=1, help="K answers in sample mode.")]
LLMTemp = Annotated[float, typer.Option("--llm-temperature", envvar="IHAC_LLM_TEMPERATURE", min=0.0, help="Sampling temperature.")]
LLMCache = Annotated[Path | None, typer.Option("--llm-cache", envvar="IHAC_LLM_CACHE", help="Prompt cache directory [default: user cache dir].")]
NoLLMCache = Annotated[bool, typer.Option("--no-llm-cache", help="Do not read or write the disk cache.")]


def _families() -> str:
    """The family names ``--env`` takes, each with the task it selects."""
    return ", ".join(f"{family} ({task})" for family, task in family_defaults().items())


def _with_set(ctx: typer.Context, pairs: list[str], options: dict[str, tuple[str, str, Any]]) -> dict[str, Any]:
    """The config fields given by ``--set`` and by their own options (field -> (parameter,
    as typed, value; None: not given)), as one dict. A field given both ways on the command
    line is a one-line error naming both; an option's value from its environment variable or
    its default gives way to ``--set``."""
    overrides = parse_overrides(pairs)
    merged = dict(overrides)
    for name, (param, typed, value) in options.items():
        if value is None:
            continue
        if name in overrides:
            source = ctx.get_parameter_source(param)
            if source is not None and source.name != "COMMANDLINE":
                continue
            raw = next(p for p in reversed(pairs) if p.partition("=")[0].strip().replace("-", "_") == name)
            raise UserError(f"{typed} and --set {raw.strip()} both set {name}; give one of them")
        merged[name] = value
    return merged


@app.command()
@user_errors
def train(
    ctx: typer.Context,
    env: Annotated[str | None, typer.Option("--env", "-e", help=f"Task: {describe_tasks()}; or a family: "
                                                               f"{_families()} [default: {TrainConfig.env}].")] = None,
    method: Annotated[str | None, typer.Option(help=f"Algorithm: {', '.join(method_names())} [default: {default_method().name}].")] = None,
    seed: Annotated[int | None, typer.Option(min=0, help="Random seed; 0 is a seed like any other [default: 0].")] = None,
    iterations: Annotated[int | None, Positive(help="Training iterations [default: 200].")] = None,
    num_envs: Annotated[int | None, Positive("--num-envs", help="Parallel envs [default: 8].")] = None,
    runs_dir: RunsDir = Path("runs"),
    run_name: Annotated[str | None, typer.Option(help="Run directory name [default: ENV-METHOD-seedSEED].")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override any config field: --set learning_rate=3e-4 (repeatable).")] = None,
    resume: Annotated[Path | None, typer.Option(help="Continue the interrupted run in this directory. Its checkpoint "
                                                     "pickles the envs and is unpickled: resume only your own runs.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    tensorboard: Annotated[bool, typer.Option("--tensorboard", help="Also write TensorBoard scalars under RUN_DIR/tensorboard "
                                                                    "(pip install 'ihac-cli[tensorboard]').")] = False,
    variant: Annotated[str | None, typer.Option(help=f"Ablation variant of {proposed().name}: {', '.join(variant_names())}.")] = None,
    llm: Annotated[str | None, _llm_backend_option(f" [default: {TrainConfig.llm_backend}]")] = None,
    llm_mode: Annotated[str | None, typer.Option("--llm-mode", envvar="IHAC_LLM_MODE", help=f"{one_of(LLM_MODES)} [default: the method's].")] = None,
    llm_model: LLMModel = None,
    llm_base_url: LLMBaseURL = None,
    llm_samples: Annotated[int | None, typer.Option("--llm-samples", envvar="IHAC_LLM_SAMPLES", min=1, help="K answers in sample mode [default: 5].")] = None,
    llm_temperature: Annotated[float | None, typer.Option("--llm-temperature", envvar="IHAC_LLM_TEMPERATURE", min=0.0, help="Sampling temperature [default: 1.0].")] = None,
    llm_cache: LLMCache = None,
    no_llm_cache: NoLLMCache = False,
    llm_allow_insecure: Annotated[bool, typer.Option("--llm-allow-insecure", help="Allow sending the API key over plain "
                                                     "HTTP to a server off loopback.")] = False,
    llm_on_miss: Annotated[str | None, typer.Option("--llm-on-miss", envvar="IHAC_LLM_ON_MISS",
                                                    help=f"--llm answers:FILE, a prompt the set lacks: {one_of(LLM_ON_MISS)} "
                                                         f"[default: {TrainConfig.llm_on_miss}].")] = None,
) -> None:
    """Train an agent; writes config.json, metrics.csv, eval.csv, checkpoints and result.json."""
    from .trainer import train as run_training

    if resume is not None:
        named = {"env": env, "method": method, "seed": seed, "iterations": iterations, "num_envs": num_envs,
                 "run_name": run_name, "set": set_, "variant": variant, "llm": llm, "llm_mode": llm_mode,
                 "llm_model": llm_model, "llm_base_url": llm_base_url, "llm_samples": llm_samples,
                 "llm_temperature": llm_temperature, "llm_cache": llm_cache, "no_llm_cache": no_llm_cache or None,
                 "llm_on_miss": llm_on_miss, "tensorboard": tensorboard or None,
                 "llm_allow_insecure": llm_allow_insecure or None}
        given = [k for k, v in named.items() if v not in (None, [])]
        if given:
            raise UserError(f"--resume continues a run with its stored config; drop {', '.join('--' + g.replace('_', '-') for g in given)}")
        cfg = rundir.load_run_config(resume)
        if (resume / rundir.RESULT).exists():
            err.print(f"{resume} already finished; nothing to do")
            return
        run_dir = resume
    else:
        options = {"env": ("env", f"--env {env}", env), "method": ("method", f"--method {method}", method),
                   "seed": ("seed", f"--seed {seed}", seed), "iterations": ("iterations", f"--iterations {iterations}", iterations),
                   "num_envs": ("num_envs", f"--num-envs {num_envs}", num_envs),
                   "variant": ("variant", f"--variant {variant}", variant), "llm_backend": ("llm", f"--llm {llm}", llm),
                   "llm_mode": ("llm_mode", f"--llm-mode {llm_mode}", llm_mode),
                   "llm_model": ("llm_model", f"--llm-model {llm_model}", llm_model),
                   "llm_base_url": ("llm_base_url", f"--llm-base-url {llm_base_url}", llm_base_url),
                   "llm_samples": ("llm_samples", f"--llm-samples {llm_samples}", llm_samples),
                   "llm_temperature": ("llm_temperature", f"--llm-temperature {llm_temperature}", llm_temperature),
                   "llm_on_miss": ("llm_on_miss", f"--llm-on-miss {llm_on_miss}", llm_on_miss),
                   "llm_allow_insecure": ("llm_allow_insecure", "--llm-allow-insecure", llm_allow_insecure or None),
                   "llm_cache": ("no_llm_cache", "--no-llm-cache", "") if no_llm_cache else
                   ("llm_cache", f"--llm-cache {llm_cache}", str(llm_cache) if llm_cache else None),
                   "tensorboard": ("tensorboard", "--tensorboard", True if tensorboard else None)}
        explicit = _with_set(ctx, set_ or [], options)
        if explicit.get("variant") and "method" not in explicit:
            explicit["method"] = proposed().name
        cfg = resolve_config(**explicit)
        if cfg.tensorboard:
            from .tensorboard import require_tensorboard

            require_tensorboard()
        check_teacher(cfg)
        run_dir = rundir.create_run_dir(runs_dir, run_name or rundir.default_run_name(cfg), cfg)
    err.print(f"run directory: {run_dir}")
    try:
        with _signals_end_the_command():
            result = run_training(cfg, run_dir, resume=resume is not None, progress=not quiet)
    except (KeyboardInterrupt, Interrupted) as exc:
        code = exc.exit_code if isinstance(exc, Interrupted) else 130
        typer.echo(f"interrupted ({signal.Signals(code - 128).name}): {run_dir} keeps everything up to its last "
                   f"checkpoint; continue it with 'ihac train --resume {run_dir}'", err=True)
        raise typer.Exit(code) from None
    except UserError as exc:
        if resume is None and cfg.llm_on_miss == "error" and "holds no answer for this" in str(exc):
            # --resume would ask the same prompt again, and refuses a changed --llm-on-miss.
            raise UserError(f"{str(exc).split('; rerun with')[0]}; {run_dir} keeps the run up to its last checkpoint, "
                            "but it cannot go on with this set: rerun the same 'ihac train' command with "
                            f"--llm-on-miss uniform (or ask:local) --run-name {run_dir.name}-on-miss, or export a "
                            "fuller set") from None
        raise
    for line in run_summary(cfg, result, run_dir):
        out.print(line, highlight=False, soft_wrap=True)


def check_teacher(cfg: Any) -> None:
    """What can be wrong with a run's teacher before anything trains, checked before its run
    directory exists (afterwards the fix would meet 'already exists'): the settings, an
    answer set that cannot be read or holds another model's answers than it names, and an
    openai backend (also as --llm-on-miss ask:openai) without a base URL or a model."""
    from dataclasses import replace

    from .trainer import llm_settings

    settings = llm_settings(cfg)
    asked = [settings.backend]
    if settings.backend.startswith("answers:"):
        from .llm.answers import read_answers, resolve_set

        path = resolve_set(settings.backend[len("answers:"):])
        header, _ = read_answers(path)  # also refuses a set holding another model's answers than it names
        named = f"{header['backend']}:{header['model']}"
        if cfg.llm_model and cfg.llm_model != header["model"]:
            raise UserError(f"the answer set {path.name} holds the answers of {named}, not of --llm-model "
                            f"{cfg.llm_model}; drop --llm-model (the set names its model) or use that model's set")
        if settings.on_miss.startswith("ask:"):
            asked.append(settings.on_miss[len("ask:"):])
    if "openai" in asked and cfg.switches.llm:
        from .llm.gateway import make_backend

        make_backend(replace(settings, backend="openai")).client.close()  # checks the URL, model and key's scheme


@contextmanager
def _signals_end_the_command() -> Iterator[None]:
    """SIGTERM raises ``Interrupted`` in this process (not in a worker it forks) while the
    block runs, so a run killed politely says how to go on instead of vanishing."""
    me = os.getpid()

    def handler(signum: int, frame: Any) -> None:
        if os.getpid() != me:  # a forked worker: die as SIGTERM would
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        raise Interrupted(signum)

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_summary(cfg: Any, result: dict[str, Any], run_dir: Path) -> list[str]:
    """What a finished run tells its user: the final test, the teacher's tokens, the phase
    switch, where the run is and what to run next."""
    def test_line(test: dict[str, Any]) -> str:
        ok = test.get("avg_steps_success")
        on_ok = f" ({ok:.1f} on successes)" if ok == ok and ok is not None else ""
        unlocked = [f"{name} {test[name]:.0%}" for name in get_task(cfg.env).outcomes if name in test]
        return (f"success {test['success_rate']:.2f} ± {test['success_se']:.2f}, avg steps {test['avg_steps']:.1f}{on_ok}, "
                f"avg return {test['avg_return']:.3f}" + (f"; unlocked: {', '.join(unlocked)}" if unlocked else ""))

    final, best = result["final_test"], result["best_test"]
    minutes = result["train_time_s"] / 60
    lines = [f"{cfg.env} {cfg.variant or cfg.method} seed {cfg.seed}: {result['iterations']} iterations, "
             f"{result['env_steps']:,} env steps, {minutes:.1f} min",
             f"  final test, last checkpoint ({final['test_episodes']} held-out layouts): {test_line(final)}"]
    if best.get("iteration") != final.get("iteration"):
        lines.append(f"  best checkpoint (iteration {best['iteration']}) on the same layouts: {test_line(best)}")
    led = result.get("llm") or {}
    if result.get("teacher"):
        misses = led.get("misses") or 0  # queries the answer set lacked, answered uniformly
        asked = led.get("requests", 0) + led.get("cache_hits", 0) + misses
        lines.append(f"  teacher {result['teacher']}: {asked:,} queries ({led.get('requests', 0):,} sent, "
                     f"{led.get('cache_hits', 0):,} from the prompt cache"
                     + (f", {misses:,} the answer set lacked, answered uniformly" if misses else "")
                     + f"); tokens billed {led.get('billed_tokens', 0):,}, requested {led.get('requested_tokens', 0):,}")
    switch = result.get("switch")
    if switch:
        n = switch["iteration"]
        ent = switch.get("entropy_end_il")
        lines.append(f"  phase I (imitation, teacher asked) iterations 1-{n}, phase II (PPO, no teacher) {n + 1}-"
                     f"{result['iterations']}" + (f"; policy entropy at the switch {ent:.2f}" if ent is not None else ""))
    lines += [f"  run directory: {run_dir}",
              f"  next: ihac eval {run_dir} --episodes 500   |   ihac report --runs {run_dir.parent} --out reports"]
    return lines


def _print_eval(title: str, stats: dict[str, Any], as_json: bool, outcomes: tuple[str, ...] = ()) -> None:
    if as_json:  # strict JSON: avg_steps_success of an evaluation without a success is null, not NaN
        typer.echo(rundir.strict_json(stats, sort_keys=True))
        return
    table = Table(title=title)
    for col in ("episodes", "success rate", "avg steps", "avg steps (successes)", "avg return"):
        table.add_column(col, justify="right")
    table.add_row(str(stats["episodes"]), f"{stats['success_rate']:.3f} ± {stats['success_se']:.3f}",
                  f"{stats['avg_steps']:.1f} ± {stats['std_steps']:.1f}", f"{stats['avg_steps_success']:.1f}",
                  f"{stats['avg_return']:.3f} ± {stats['std_return']:.3f}")
    out.print(table)
    if outcomes:  # e.g. Crafter's achievements: share of the episodes that unlocked each
        out.print("  unlocked in: " + ", ".join(f"{name} {stats[name]:.0%}" for name in outcomes), soft_wrap=True)


@app.command("eval")
@user_errors
def eval_(
    run_dir: Annotated[Path, typer.Argument(help="A run directory made by 'ihac train'.")],
    episodes: Annotated[int | None, Positive(help="Episodes to play [default: the run's final_eval_episodes].")] = None,
    checkpoint: Annotated[str, typer.Option(help="Which checkpoint: latest (result.json's final_test) or best "
                                                 "(its best_test).")] = "latest",
    seed: Annotated[int | None, typer.Option(min=0, help="First episode seed [default: the run's final test set].")] = None,
    deterministic: Annotated[bool | None, typer.Option("--deterministic/--sample", help="Argmax actions, or sample "
                                                       "them [default: as the run evaluated].")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Evaluate a run's latest or best checkpoint on held-out layouts. With no options it plays
    the run's own final test exactly (result.json's final_test; --checkpoint best: best_test)."""
    from .evaluate import final_test, load_policy

    cfg, task, net, iteration = load_policy(run_dir, checkpoint)
    stats = final_test(cfg, task, net, episodes, seed, deterministic)
    n = stats.pop("test_episodes")
    _print_eval(f"{cfg.env} {cfg.method} seed {cfg.seed} ({checkpoint} checkpoint, iteration "
                f"{iteration if iteration is not None else '?'})", {"episodes": n, **stats}, as_json, task.outcomes)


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
    _print_eval(f"{task.name}: expert options through the ActionNet", {"episodes": episodes, **stats}, as_json,
                task.outcomes)


@app.command()
@user_errors
def archive(
    runs: Annotated[Path, typer.Argument(help="A directory of runs (or sweeps) made by 'ihac train'.")],
    out_dir: Annotated[Path, typer.Option("--out", help="Where the records go, e.g. results/table1-oracle.")],
) -> None:
    """Copy the small records of finished runs (config.json, eval.csv, result.json, sweep.json) for committing.

    The same copy the other way resumes a study on a new machine: 'ihac archive
    results/<study>/<sweep> --out runs/sweeps/<sweep>', then the sweep runs only what is missing.
    """
    from .archive import archive as copy_records

    copied, in_progress, skipped = copy_records(runs, out_dir)
    for path in in_progress:
        err.print(f"in progress, not archived: {path}", markup=False, soft_wrap=True)
    for path, why in skipped:
        err.print(f"warning: not archived: {path}: {why}", markup=False, soft_wrap=True)
    if not copied:
        raise UserError(f"no finished runs under {runs}; nothing archived")
    out.print(f"archived {len(copied)} finished runs into {out_dir}; 'ihac report --runs {out_dir}' reads them")


@app.command()
@user_errors
def report(
    runs: Annotated[Path, typer.Option("--runs", envvar="IHAC_RUNS_DIR", help="Where the run directories are.")] = Path("runs"),
    out_dir: Annotated[Path, typer.Option("--out", help="Where tables and figures go.")] = Path("reports"),
    env: Annotated[str | None, typer.Option("--env", "-e", help="Only this task.")] = None,
    method: Annotated[str | None, typer.Option(help="Only this method.")] = None,
    sweep: Annotated[str | None, typer.Option(help="Only runs of this sweep (its directory name).")] = None,
    smooth: Annotated[int, typer.Option(min=1, envvar="IHAC_REPORT_SMOOTH",
                                        help="Curves: moving average over this many evaluations (1 = raw).")] = 1,
    formats: Annotated[str, typer.Option("--format", help="Table files to write, comma-separated: csv, md, json.")] = "csv,md",
    steps_axis: Annotated[str, typer.Option("--steps-axis", help="Curves' env-steps row: cut (at the longest run of the "
                                            "methods that ask a teacher), log or full.")] = "cut",
) -> None:
    """The paper's tables (CSV + Markdown) and curves (PNG) from finished runs, beside the paper's figures."""
    from . import report as rep

    if not runs.is_dir():
        raise UserError(f"{runs} is not a directory; pass --runs DIR with run directories made by 'ihac train'")
    if env:
        env = get_task(env).name
    if method and method.lower() not in method_names():
        raise UserError(f"unknown --method {method!r}; valid: {', '.join(method_names())}")
    chosen = [f.strip().lower() for f in formats.split(",") if f.strip()]
    bad = sorted(set(chosen) - {"csv", "md", "json"})
    if bad or not chosen:
        raise UserError(f"--format takes csv, md and/or json (comma-separated), got {formats!r}")
    if steps_axis not in rep.STEPS_AXES:
        raise UserError(f"--steps-axis takes {', '.join(rep.STEPS_AXES)}, got {steps_axis!r}")
    to_stdout = str(out_dir) == "-"
    if not to_stdout and out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"--out {out_dir} exists and is not a directory; pass a directory for the tables and figures "
                        "(or - for Markdown on stdout)")
    built = rep.build(runs, None if to_stdout else out_dir, env, method, sweep, smooth=smooth, formats=chosen,
                      steps_axis=steps_axis)
    found = built["found"]
    for path, why in found.skipped:
        err.print(f"skipped {path}: {why}", markup=False, soft_wrap=True)
    for path in found.in_progress:
        err.print(f"in progress, not reported: {path}", markup=False, soft_wrap=True)
    for note in found.notes:
        err.print(f"note: {note}", markup=False, soft_wrap=True)
    if not found.finished:
        raise UserError(f"no finished runs under {runs}" + (" matching the filters" if env or method or sweep else "")
                        + "; train some with 'ihac train'")
    if to_stdout:  # for scripting: every non-empty table as Markdown, nothing written
        typer.echo("\n".join([*(f"## {name}\n\n{rep.to_markdown(rows)}" for name, rows in built["tables"].items() if rows),
                              *(f"{line}\n" for line in found.footer)]), nl=False)
        return
    for name, rows in built["tables"].items():
        if rows:
            table = Table(title=name)
            for col in rows[0]:
                table.add_column(col)
            for row in rows:
                table.add_row(*[str(v) for v in row.values()])
            out.print(table)
    out.print(f"{len(found.finished)} runs reported; tables ({', '.join(chosen)}) and {len(built['figures'])} figures "
              f"in {out_dir} (paper_* columns are the paper's own figures)")


# --- sweeps ----------------------------------------------------------------------------
def _sweep_common(ctx: typer.Context, kind: str, env: str | None, runs, description: dict, sweep_dir: Path | None,
                  runs_dir: Path, iterations: int | None, workers: int, dry_run: bool, set_: list[str] | None,
                  llm: str | None, executor: str = "local", ray_address: str | None = None,
                  base: dict | None = None, batch_seeds: int = 1) -> None:
    from . import sweep

    options = {"env": ("env", f"--env {env}", env), "iterations": ("iterations", f"--iterations {iterations}", iterations),
               "llm_backend": ("llm", f"--llm {llm}", llm)}
    given = _with_set(ctx, set_ or [], options)
    for name in sorted({k for r in runs for k in r.overrides} & set(parse_overrides(set_ or []))):
        raw = next(p for p in set_ or [] if p.partition("=")[0].strip().replace("-", "_") == name)
        how = "choose runs with --only" if kind == "sweep" else ("choose them with --seeds" if name == "seed"
                                                                 else "choose them with its own options")
        err.print(f"warning: --set {raw.strip()} does not apply: the {kind} grid sets {name} for each run ({how})",
                  markup=False, soft_wrap=True)
    base = {**(base or {}), **given}
    base["env"] = get_task(base.get("env", "SimpleDoorKey")).name
    # A grid over env names no single env in its directory name.
    envs_in_grid = any("env" in r.overrides for r in runs)
    target = sweep_dir or runs_dir / "sweeps" / "-".join([kind, *([] if envs_in_grid else [base["env"]]),
                                                         *description.get("tag", [])])
    description = {k: v for k, v in description.items() if k != "tag"}
    if dry_run:
        configs = [resolve_config(**{**base, **r.overrides}) for r in runs]
        table = Table(title=f"{kind} -> {target}  ({len(runs)} runs)")
        dicts = [c.to_dict() for c in configs]
        # The fields the runs differ in (and the length), so the grid reads at any width.
        shown = ["iterations"] + [k for k in dicts[0] if k != "iterations" and len({repr(d[k]) for d in dicts}) > 1]
        for col in ("run", "status", *shown):
            table.add_column(col, overflow="fold")
        for r, d in zip(runs, dicts):
            table.add_row(r.name, sweep.status(target / r.name), *[str(d[k]) for k in shown])
        out.print(table)
        return
    checked = set()
    for r in runs:  # a teacher that cannot work fails before any run directory exists
        cfg = resolve_config(**{**base, **r.overrides})
        teacher = (cfg.llm_backend, cfg.llm_model, cfg.llm_base_url, cfg.llm_on_miss, cfg.llm_allow_insecure,
                   cfg.switches.llm)
        if teacher not in checked:
            check_teacher(cfg)
            checked.add(teacher)
        # A grid's values name its runs' directories: none may leave the sweep's.
        rundir.check_run_name(target, r.name, fix="use grid values without '..' (they name the run directories)")
    if batch_seeds > 1:
        from .batch import check_batchable

        settings = {(c.env, c.reward, c.encoder): c for c in (resolve_config(**{**base, **r.overrides}) for r in runs)}
        for cfg in settings.values():
            check_batchable(cfg)
    if target.exists() and not target.is_dir():
        raise UserError(f"the sweep directory {target} exists and is not a directory; pass another --sweep-dir")
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file above it, no permission, ...
        raise UserError(f"cannot make the sweep directory {target}: {exc.strerror}; "
                        f"{write_advice(exc, target.parent)}, or pass another --sweep-dir") from None
    configs = sweep.prepare(target, {"kind": kind, **description}, runs, base)
    outcome = sweep.run_sweep(target, runs, configs, workers, echo=lambda m: err.print(m, markup=False, soft_wrap=True),
                              executor=executor, ray_address=ray_address, batch_seeds=batch_seeds)
    failed = [n for n, o in outcome.items() if o.startswith("failed")]
    out.print(f"{kind} sweep {target}: {len(outcome) - len(failed)}/{len(outcome)} runs finished"
              + (f"; failed (rerun to retry): {', '.join(failed)}" if failed else ""))
    if failed:
        raise typer.Exit(1)


SweepDir = Annotated[Path | None, typer.Option("--sweep-dir", help="Sweep directory [default: RUNS_DIR/sweeps/KIND-ENV...].")]
Workers = Annotated[int, typer.Option(min=1, help="Runs in parallel (local process pool).")]
DryRun = Annotated[bool, typer.Option("--dry-run", help="Print the grid and exit.")]
BatchSeeds = Annotated[int, typer.Option("--batch-seeds", min=1, help=(
    "Train up to this many seeds of one setting together in one process (one run directory "
    "each, as alone; their acting batched, their PPO steps one seed at a time)."))]
SetOpt = Annotated[list[str] | None, typer.Option("--set", help="Config override for every run (repeatable).")]
Executor = Annotated[str, typer.Option(help="local (process pool) or ray.")]
SweepLLM = Annotated[str | None, _llm_backend_option(f" [default: {TrainConfig.llm_backend}]")]
RayAddress = Annotated[str | None, typer.Option("--ray-address", envvar="RAY_ADDRESS",
                                                help="Ray cluster to join [default: start a local instance].")]


@app.command()
@user_errors
def ablate(
    ctx: typer.Context,
    env: Annotated[str, typer.Option("--env", "-e", help="Task (the paper: KeyInBox).")] = "KeyInBox",
    variant: Annotated[list[str] | None, typer.Option(help="Variant(s) to run (repeatable) [default: all five].")] = None,
    seeds: Annotated[str, typer.Option(help="Seeds: 0-4 or 0,1,2.")] = "0-4",
    iterations: Annotated[int | None, Positive(help="Iterations per run [default: the config's].")] = None,
    runs_dir: RunsDir = Path("runs"), sweep_dir: SweepDir = None, workers: Workers = 1, dry_run: DryRun = False,
    set_: SetOpt = None,
    llm: SweepLLM = None, executor: Executor = "local", ray_address: RayAddress = None, batch_seeds: BatchSeeds = 1,
) -> None:
    """The paper's ablation (§4.5): Base, NP, NP+NS, NP+NS+IL, NP+NS+IL+TV over seeds."""
    from . import sweep

    seed_list = sweep.parse_seeds(seeds)
    runs = sweep.ablation_grid(list(variant or []), seed_list)
    variants = sorted({r.overrides["variant"] for r in runs}, key=lambda v: variant_names().index(v))
    _sweep_common(ctx, "ablate", env, runs, {"variants": variants, "seeds": seed_list}, sweep_dir, runs_dir,
                  iterations, workers, dry_run, set_, llm, executor, ray_address, batch_seeds=batch_seeds)


@app.command()
@user_errors
def sensitivity(
    ctx: typer.Context,
    env: Annotated[str, typer.Option("--env", "-e", help="Task.")] = "SimpleDoorKey",
    param: Annotated[str, typer.Option(help="p (IL fraction), r (α:(1-α), e.g. 1:3), lambda (λ decay) or teacher-noise.")] = "p",
    values: Annotated[str, typer.Option(help="Comma-separated values, e.g. 0.05,0.10,0.15 or 1:3,1:1,3:1.")] = "0.05,0.10,0.15",
    seeds: Annotated[str, typer.Option(help="Seeds: 0-4 or 0,1,2.")] = "0-2",
    iterations: Annotated[int | None, Positive(help="Iterations per run [default: the config's].")] = None,
    runs_dir: RunsDir = Path("runs"), sweep_dir: SweepDir = None, workers: Workers = 1, dry_run: DryRun = False,
    set_: SetOpt = None,
    llm: SweepLLM = None, executor: Executor = "local", ray_address: RayAddress = None, batch_seeds: BatchSeeds = 1,
) -> None:
    """IHAC's sensitivity to p, r = α:(1-α), the λ decay, or teacher noise (paper appendix C)."""
    from . import sweep

    pairs = sweep.parse_values(param, values)
    seed_list = sweep.parse_seeds(seeds)
    runs = sweep.sensitivity_grid(param, pairs, seed_list)
    _sweep_common(ctx, "sensitivity", env, runs, {"param": param, "values": [p for p, _ in pairs], "seeds": seed_list,
                                             "tag": [param]}, sweep_dir, runs_dir, iterations, workers, dry_run, set_, llm,
                  executor, ray_address, batch_seeds=batch_seeds)


@app.command("sweep")
@user_errors
def sweep_cmd(
    ctx: typer.Context,
    grid: Annotated[Path, typer.Option("--grid", help="JSON/TOML file (base = {...}, grid = {field = [values]}) "
                                                      f"or a shipped grid: {', '.join(shipped_grids())}.")],
    runs_dir: RunsDir = Path("runs"), sweep_dir: SweepDir = None, workers: Workers = 1, dry_run: DryRun = False,
    set_: SetOpt = None, executor: Executor = "local", ray_address: RayAddress = None,
    only: Annotated[list[str] | None, typer.Option("--only", help="Run only part of the grid: FIELD=V1,V2 "
                                                                  "(repeatable), e.g. env=TDK,RBK or seed=0-2.")] = None,
    batch_seeds: BatchSeeds = 1,
) -> None:
    """Any grid of config fields, as a resumable sweep (cartesian product of the grid's lists)."""
    from . import sweep

    name, runs, base = sweep.grid_file(grid)
    if only:
        runs = sweep.select(runs, only)
    _sweep_common(ctx, "sweep", None, runs, {"grid": name, "tag": [name]}, sweep_dir, runs_dir, None, workers, dry_run,
                  set_, None, executor, ray_address, base=base, batch_seeds=batch_seeds)


# --- the LLM teacher -------------------------------------------------------------------
llm_app = typer.Typer(help="Ask the LLM teacher, inspect its cache, measure it against the expert.",
                      no_args_is_help=True, rich_markup_mode=None)
app.add_typer(llm_app, name="llm")



def _source(llm: str, mode: str, model: str | None, base_url: str | None, api_key: str | None, samples: int,
            temperature: float, cache: Path | None, no_cache: bool) -> Any:
    from .llm.cache import default_cache_dir
    from .llm.gateway import LLMSettings
    from .llm.sources import make_source

    settings = LLMSettings(backend=llm, mode=mode, model=model, base_url=base_url, samples=samples,
                           temperature=temperature,
                           cache_dir=None if no_cache else str(cache or default_cache_dir())).validate()
    return make_source(settings, api_key=api_key, cache_required=cache is not None)


PromptStyle = Annotated[str, typer.Option("--prompt", help="Prompt style: ihac (the paper's: title, description, "
                                                           "examples) or baseline (LLM4Teach/LLMxHRL's).")]


@llm_app.command("ask")
@user_errors
def llm_ask(
    env: Annotated[str, typer.Option("--env", "-e", help="Task name or abbreviation.")] = "SimpleDoorKey",
    obs: Annotated[str, typer.Option("--obs", help="A Trans text, e.g. 'Agent sees <box>, holds <nothing>.'")] = "Agent sees nothing, holds nothing.",
    option: Annotated[list[str] | None, typer.Option("--option", help="Offer these options instead (repeatable).")] = None,
    llm: LLMBackend = "local", llm_mode: LLMMode = "score", llm_model: LLMModel = None, llm_base_url: LLMBaseURL = None,
    llm_api_key: LLMKey = None, llm_samples: LLMSamples = 5, llm_temperature: LLMTemp = 1.0,
    llm_cache: LLMCache = None, no_llm_cache: NoLLMCache = False, prompt: PromptStyle = DEFAULT_STYLE,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Print the teacher's distribution over the options offered for a state description."""
    task = get_task(env)
    if llm == ORACLE:
        raise UserError("the oracle needs a real state, not a text; use 'ihac llm agree --llm oracle'")
    text = obs.replace("<", "").replace(">", "").strip()
    labels = list(option) if option else task.text_options(text)
    gw = _source(llm, llm_mode, llm_model, llm_base_url, llm_api_key, llm_samples, llm_temperature, llm_cache,
                  no_llm_cache)
    from .llm.prompts import load_template

    load_template(task.name, style=prompt)  # a bad --prompt fails before the model loads
    dist = gw.option_distribution(task, text, labels, template=prompt)
    totals = gw.ledger.totals()
    if as_json:
        typer.echo(rundir.strict_json({"task": task.name, "observation": text, "teacher": gw.name, "mode": llm_mode,
                                       "distribution": dict(zip(labels, map(float, dist))), "ledger": totals}))
        return
    table = Table(title=f"{task.name}: {text}  ({gw.name}, {llm_mode}, {prompt} prompt)")
    table.add_column("option")
    table.add_column("probability", justify="right")
    for label, p in sorted(zip(labels, dist), key=lambda x: -x[1]):
        table.add_row(label, f"{p:.3f}")
    out.print(table)
    out.print(f"requests {totals['requests']}, cache hits {totals['cache_hits']}, tokens billed "
              f"{totals['billed_tokens']}, requested {totals['requested_tokens']}, parse failures {totals['parse_failures']}")


@llm_app.command("export")
@user_errors
def llm_export(
    out_file: Annotated[Path, typer.Option("--out", help="The answer set to write (.jsonl, or .jsonl.gz).")],
    env: Annotated[str | None, typer.Option("--env", "-e", help="Only this task's answers.")] = None,
    model: Annotated[str | None, typer.Option("--model", help="Only this model's answers: BACKEND:MODEL, e.g. "
                                                              "local:SmolLM2-135M-Instruct.Q4_1.")] = None,
    llm_cache: LLMCache = None,
) -> None:
    """Write the prompt cache's answers as a teacher answer set (JSON lines, sorted, with a content hash)."""
    from .llm.answers import export_answers
    from .llm.cache import PromptCache, default_cache_dir

    task = get_task(env).name if env else None
    if out_file.is_dir() or not out_file.name:
        raise UserError(f"--out {out_file} is a directory; name the answer set's file, e.g. {out_file / 'answers.jsonl.gz'}")
    if out_file.exists() or out_file.is_symlink():
        # Runs record a set's sha256 and refuse to resume on another: an export never replaces one.
        raise UserError(f"--out {out_file} already exists; an answer set is never overwritten (runs that used it "
                        "would not resume): choose another --out, or move it away first")
    cache = PromptCache(llm_cache or default_cache_dir(), required=True)
    try:
        header = export_answers(cache, out_file, task, model)
    finally:
        cache.close()
    out.print(f"wrote {header['entries']} answers of {header['backend']}:{header['model']} "
              f"({', '.join(header['tasks'])}) to {out_file}, sha256 {header['sha256'][:12]}")


@llm_app.command("import")
@user_errors
def llm_import(
    answers: Annotated[Path, typer.Argument(help="An answer set made by 'ihac llm export'.")],
    as_model: Annotated[str | None, typer.Option("--as-model", help="Load the answers as this model's: BACKEND:MODEL.")] = None,
    llm_cache: LLMCache = None,
) -> None:
    """Load a teacher answer set into the prompt cache (checked against its content hash)."""
    from .llm.answers import import_answers
    from .llm.cache import PromptCache, default_cache_dir

    cache = PromptCache(llm_cache or default_cache_dir(), required=True)
    try:
        header = import_answers(answers, cache, as_model)
    finally:
        cache.close()
    out.print(f"imported {header['entries']} answers into {cache.directory} as {header['imported_as']}")


@llm_app.command("stats")
@user_errors
def llm_stats(llm_cache: LLMCache = None) -> None:
    """Print the prompt cache's location, entries and size."""
    from .llm.cache import PromptCache, default_cache_dir

    cache = PromptCache(llm_cache or default_cache_dir(), required=llm_cache is not None)
    stats = cache.stats()
    cache.close()
    size = "n/a" if stats["bytes"] is None else f"{stats['bytes'] / 1024:.1f} KiB"
    out.print(f"cache {stats['directory']}: {stats['entries']} entries, {size}")


@llm_app.command("agree")
@user_errors
def llm_agree(
    env: Annotated[str, typer.Option("--env", "-e", help="Task name or abbreviation.")] = "SimpleDoorKey",
    episodes: Annotated[int, Positive(help="Expert-driven episodes.")] = 50,
    seed: Annotated[int, typer.Option(min=0, help="First episode seed.")] = 0,
    llm: LLMBackend = "local", llm_mode: LLMMode = "score", llm_model: LLMModel = None, llm_base_url: LLMBaseURL = None,
    llm_api_key: LLMKey = None, llm_samples: LLMSamples = 5, llm_temperature: LLMTemp = 1.0,
    llm_cache: LLMCache = None, no_llm_cache: NoLLMCache = False, prompt: PromptStyle = DEFAULT_STYLE,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
    teacher_noise: Annotated[float, typer.Option("--teacher-noise", min=0.0, max=1.0,
                                                 help="ε of the teacher-noise studies, applied as in training.")] = 0.0,
    noise_kind: Annotated[str, typer.Option("--teacher-noise-kind", help=f"{one_of(NOISE_KINDS)}.")] = TrainConfig.teacher_noise_kind,
    noise_seed: Annotated[int, typer.Option("--noise-seed", min=0, help="The run seed the systematic noise is drawn "
                                                                       "with.")] = 0,
) -> None:
    """Agreement of the teacher's top option with the expert's, and its success driving the ActionNet."""
    from .agreement import agreement
    from .llm.prompts import load_template

    task = get_task(env)
    load_template(task.name, style=prompt)
    gw = _source(llm, llm_mode, llm_model, llm_base_url, llm_api_key, llm_samples, llm_temperature, llm_cache,
                  no_llm_cache)
    if noise_kind not in NOISE_KINDS:
        raise UserError(f"--teacher-noise-kind must be {one_of(NOISE_KINDS)}, got {noise_kind!r}")
    stats = agreement(gw, task, episodes, seed, template=prompt, noise=(teacher_noise, noise_kind, noise_seed))
    if as_json:
        typer.echo(rundir.strict_json(stats))
        return
    led = stats["ledger"]
    out.print(f"{task.name}, teacher {stats['teacher']} ({stats['mode']}, {prompt} prompt), "
              f"{episodes} expert-driven episodes:")
    out.print(f"  agreement with the expert: {stats['agreement_distinct']:.3f} over {stats['distinct_prompts']} "
              f"distinct prompts, {stats['agreement_steps']:.3f} over all steps; mean probability of the "
              f"expert's option {stats['expert_probability']:.3f}")
    out.print(f"  teacher driving the ActionNet: success {stats['teacher_success_rate']:.3f}, "
              f"avg steps {stats['teacher_avg_steps']:.1f}")
    out.print(f"  requests {led['requests']}, cache hits {led['cache_hits']}, tokens billed {led['billed_tokens']}, "
              f"requested {led['requested_tokens']}, parse failures {led['parse_failures']}")


def main(argv: list[str] | None = None) -> int:
    """Console entry point: usage errors, user errors and internal errors all end in one line.

    ``--debug`` (anywhere on the command line, or ``IHAC_DEBUG=1``) re-raises an internal
    error so its traceback is shown.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args or os.environ.get("IHAC_DEBUG", "") not in ("", "0")
    args = [a for a in args if a != "--debug"]
    try:
        with _signals_end_the_command():  # SIGTERM ends any command as one line, like Ctrl-C
            code = app(args=args, standalone_mode=False, prog_name=PROGRAM)
        return code if isinstance(code, int) else 0
    except Interrupted as exc:
        typer.echo(f"interrupted ({signal.Signals(exc.signum).name})", err=True)
        return exc.exit_code
    except click_exc.UsageError as exc:
        cmd = exc.ctx.command_path if exc.ctx else PROGRAM
        typer.echo(f"error: {exc.format_message()} (see '{cmd} --help')", err=True)
        return 2
    except click_exc.ClickException as exc:
        typer.echo(f"error: {exc.format_message()}", err=True)
        return exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("interrupted (SIGINT)", err=True)
        return 130
    except typer.Exit as exc:
        return exc.exit_code
    except Exception as exc:
        if debug:
            raise
        typer.echo(f"internal error: {exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ''}; "
                   "rerun with --debug for the traceback", err=True)
        return 1


if __name__ == "__main__":
    sys.exit(main())
