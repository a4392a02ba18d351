"""IHAC's hand-over from phase I to phase II, per setting, from finished runs (or their
archived records): the student's evaluated success before and after the switch, training
success, value loss, clip fraction and policy entropy in windows around it, env steps to a
*sustained* success of 0.9 in phase II (the first evaluation after the switch from which the
mean of ten consecutive evaluations is >= 0.9) and the final test.

    python benchmarks/switch.py results/table1-oracle results/switch-kappa0 ... [--env KeyInBox]

Each path is read with ``ihac_cli.results`` (the report's own DataFrame API); runs are grouped
by env and setting (the config fields in which the settings differ name the row).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pandas as pd

from ihac_cli.config import TrainConfig
from ihac_cli.experiments import OWN_TABLE_KINDS, distinct_runs
from ihac_cli.results import INERT_WHILE, load_evals, load_runs

SUSTAIN = 10  # evaluations (200 iterations at the paper's eval_every = 20)


def sustained(curve: pd.DataFrame, after: int = 0, threshold: float = 0.9) -> float:
    """Env steps at the first evaluation after iteration ``after`` (the switch) from which the
    mean of SUSTAIN consecutive evaluations is >= threshold. Counting only phase II matters: a
    window inside phase I, or one straddling the switch, can pass before the student falls."""
    curve = curve[curve["iteration"] > after]
    sr = curve["success_rate"].to_numpy()
    if len(sr) < SUSTAIN:
        return np.nan
    ma = np.convolve(sr, np.ones(SUSTAIN) / SUSTAIN, mode="valid")
    hits = np.nonzero(ma >= threshold)[0]
    return float(curve["env_steps"].iloc[hits[0]]) if len(hits) else np.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="+")
    ap.add_argument("--env", default=None)
    ap.add_argument("--markdown", action="store_true", help="one Markdown table row per setting (docs/results.md)")
    args = ap.parse_args()
    # ihac+ is ihac with the anchor KL: its rows are named by the fields it sets.
    runs = pd.concat([load_runs(p, env=args.env, method=m) for p in args.paths for m in ("ihac", "ihac+")],
                     ignore_index=True)
    evals = pd.concat([load_evals(p, env=args.env, method=m) for p in args.paths for m in ("ihac", "ihac+")],
                      ignore_index=True)
    # Ablation and sensitivity sweeps are studies of their own (an ablation variant without
    # phase I has no hand-over); the same experiment and seed in two studies (Table 1's run and
    # a study's ε = 0 point) counts once.
    runs = runs[~runs["sweep_kind"].isin(OWN_TABLE_KINDS)]
    evals = evals[evals["path"].isin(runs["path"])]
    runs, _ = distinct_runs(runs)
    defaults = TrainConfig()  # a row is named by the fields in which it departs from the defaults (the paper's)
    # A field absent from a setting has no effect there (results.INERT_WHILE): read it as its default.
    settings = {s: {f: getattr(defaults, f, None) for f in INERT_WHILE} | json.loads(s) for s in runs["setting"].unique()}
    varying = sorted(f for f in set().union(*settings.values())
                     if len({json.dumps(c.get(f)) for c in settings.values()}) > 1 and f != "env")
    rows = []
    for (env, setting), group in runs.groupby(["env", "setting"], sort=True):
        label = ", ".join(f"{f}={settings[setting].get(f)}" for f in varying
                          if settings[setting].get(f) != getattr(defaults, f, None)) or "the paper's"
        per_run = []
        for _, run in group.iterrows():
            curve = evals[evals["path"] == run["path"]].sort_values("iteration")
            switch = int(run["phase_switch_iteration"])
            it = curve["iteration"]
            window = lambda a, b, c=curve, i=it: c.loc[(i > a) & (i <= b), "success_rate"].mean()  # noqa: E731
            per_run.append({
                "eval_before": window(switch - 100, switch), "eval_after_500": window(switch, switch + 500),
                "eval_after_1500": window(switch + 500, switch + 1500), "eval_late": window(switch + 1500, 10**9),
                "train_il_last50": run.get("switch_il_last50_success_rate"),
                "train_rl_first50": run.get("switch_rl_first50_success_rate"),
                "value_loss_rl_first50": run.get("switch_rl_first50_value_loss"),
                "value_loss_rl_51_500": run.get("switch_rl_51_500_value_loss"),
                "clip_rl_first50": run.get("switch_rl_first50_clip_fraction"),
                "entropy_end_il": run.get("switch_entropy_end_il"),
                "entropy_rl_51_500": run.get("switch_rl_51_500_entropy"),
                "steps_to_sustained_0.9": sustained(curve, switch), "final": run["final_success_rate"],
                "time_s": run["train_time_s"]})
        frame = pd.DataFrame(per_run).astype(float)
        reached = frame["steps_to_sustained_0.9"].dropna()
        row = {"env": env, "setting": label, "seeds": len(frame)}
        for col in frame.columns:
            if col == "steps_to_sustained_0.9":
                row[col] = (f"{reached.mean() / 1000:.0f}k" if len(reached) else "-") + f" ({len(reached)}/{len(frame)})"
            elif col == "time_s":
                row["minutes"] = f"{frame[col].mean() / 60:.1f}"
            else:
                row[col] = f"{frame[col].mean():.3f} ± {frame[col].std(ddof=0):.3f}"
        rows.append(row)
    table = pd.DataFrame(rows)
    if not args.markdown:
        print(table.T.to_string(header=False))
        return
    first = lambda v: float(v.split(" ± ")[0])  # noqa: E731
    short = lambda v: " ± ".join(f"{float(x):.2f}" for x in v.split(" ± "))  # noqa: E731
    print("| env | setting | seeds | eval, last 100 it. of phase I | eval, first 500 it. of phase II | eval, 500–1,500 it. after | "
          "eval, 1,500 it. after to the end | train success, last 50 it. of phase I → first 50 of phase II | "
          "value loss, first 50 it. of phase II (51–500) | clip fraction, first 50 it. of phase II | "
          "entropy at the switch → it. 51–500 | env steps to sustained 0.9 in phase II | final test | minutes |")
    print("| --- " * 14 + "|")
    for _, r in table.iterrows():
        train = f"{float(r['train_il_last50'].split(' ± ')[0]):.2f} → {float(r['train_rl_first50'].split(' ± ')[0]):.2f}"
        print(f"| {r['env']} | {r['setting']} | {r['seeds']} | {short(r['eval_before'])} | {short(r['eval_after_500'])} | "
              f"{short(r['eval_after_1500'])} | {short(r['eval_late'])} | {train} | "
              f"{first(r['value_loss_rl_first50']):.3f} ({first(r['value_loss_rl_51_500']):.3f}) | "
              f"{first(r['clip_rl_first50']):.3f} | {first(r['entropy_end_il']):.2f} → {first(r['entropy_rl_51_500']):.2f} | "
              f"{r['steps_to_sustained_0.9']} | "
              f"{r['final']} | {r['minutes']} |")


if __name__ == "__main__":
    import _entry

    _entry.run(main)
