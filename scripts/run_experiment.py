"""Run one experiment start to finish and keep its small result files under `results/<name>/`.

    # training: one run per seed (resumable: rerunning skips runs whose files are under results/ or whose
    # run directory is complete, and continues the others from their last checkpoints)
    python scripts/run_experiment.py sac_cpu_realistic --seeds 0 1 2 --jobs 3 -- pipeline=sac_cpu uncertainty=realistic
    # scripted baselines: one evaluation per method
    python scripts/run_experiment.py baselines_realistic --methods straight_down random_search spiral_search \
        pose_servo -- uncertainty=realistic eval.trials=100
    # training, then the chapter-4 zero-shot scenarios of each run before the run counts as done
    python scripts/run_experiment.py drq_cpu_realistic --seeds 0 1 2 --scenarios robustness transferability \
        cross_domain -- pipeline=drq_cpu uncertainty=realistic

Full run directories (checkpoints, logs) go to `outputs/experiments/<name>/<run>/`; `results/<name>/<run>/`
receives only eval.csv, eval.md, eval.png, summary.json, history.csv and the resolved config.yaml, and
`results/<name>/eval.csv` the rows of every run with a `run` column (the seed or the method). The Makefile
targets `results-*` call this script with the commands that produced the committed results.

With `--scenarios`, a training run goes on, in the same job slot, to `scripts/transfer_eval.py` on its own
checkpoint (`<run>/transfer/<scenario>/eval.csv` and `transfer.md`, kept under `results/<name>/<run>/transfer/`),
so no result needs the checkpoint to outlive the machine. A run counts as committed only with every requested
scenario's file; a run trained but not yet evaluated on them resumes with the evaluation alone.
Two pseudo-scenarios follow the tables: `adaptation` (scripts/adapt.py, fine-tuning on the transferability
parts the run fails; kept under `adaptation/`) and `latents` (scripts/dump_latents.py, Fig. 4.6; `latents/`).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from peginsert.pipelines.kept_files import ADAPTATION_FILES, copy_matching

ROOT = Path(__file__).resolve().parents[1]
POLL_S = 5.0  # seconds between checks on the running jobs
KEPT_FILES = ("eval.csv", "eval.md", "eval.png", "summary.json", "report.md", "episodes.csv")


def run_commands(name: str, args: argparse.Namespace) -> list[tuple[str, list[str], Path]]:
    """(run label, main command, run directory) of every run of the experiment."""
    out = ROOT / "outputs" / "experiments" / name
    overrides = list(args.overrides)
    if args.methods:
        return [(m, [sys.executable, str(ROOT / "scripts" / "evaluate.py"), f"policy={m}", *overrides,
                     f"hydra.run.dir={out / m}", "eval.progress=false"], out / m) for m in args.methods]
    runs = []
    for seed in args.seeds:
        run_dir = out / f"seed{seed}"
        runs.append((f"seed{seed}", [sys.executable, str(ROOT / "scripts" / "train.py"), *overrides, f"seed={seed}",
                                     f"hydra.run.dir={run_dir}", "resume=auto", "progress=false"], run_dir))
    return runs


ADAPTATION = "adaptation"  # the pseudo-scenario of test-time adaptation (scripts/adapt.py), after transferability
ADAPT_BELOW, ADAPT_EPISODES = 0.9, 100  # issue 10: fine-tune on the parts under 90 % zero-shot, for 100 episodes
# The budget: a weak method fails all 6 parts, and 6 x 100 episodes of up to 100 steps is 3x its training. So the
# 2 worst parts (the thesis adapted on 2, parts 2 and 6), each stopped at its first 100 % (what Fig. 4.3 reports).
ADAPT_MAX_PARTS = 2
LATENTS = "latents"  # the pseudo-scenario of Fig. 4.6: latents on parts 1-7 and their t-SNE (scripts/dump_latents.py)
LATENT_EPISODES = 2  # per part: 7 x 2 episodes, ~1.4k latents, ~2 min of rollouts


class PseudoScenario(NamedTuple):
    """A run's step after training that is not a zero-shot table: its command and the file that marks it done."""

    command: Callable[[Path, int], list[str]]  # (run dir, trials per cell) -> argv
    marker: str  # relative to the run directory


#: in the order they run after the tables, the cheap one first
PSEUDO_SCENARIOS: dict[str, PseudoScenario] = {
    LATENTS: PseudoScenario(
        lambda run_dir, trials: [sys.executable, str(ROOT / "scripts" / "dump_latents.py"), str(run_dir),
                                 "--episodes", str(LATENT_EPISODES), "--out", str(run_dir / LATENTS)],
        "latents/separation.csv"),
    ADAPTATION: PseudoScenario(
        lambda run_dir, trials: [sys.executable, str(ROOT / "scripts" / "adapt.py"), str(run_dir), "--below",
                                 str(ADAPT_BELOW), "--max-parts", str(ADAPT_MAX_PARTS), "--episodes",
                                 str(ADAPT_EPISODES), "--stop-at-full", "--trials", str(trials), "--no-progress"],
        "adaptation/summary.json"),
}


def scenario_commands(run_dir: Path, scenarios: list[str], trials: int) -> list[list[str]]:
    """The zero-shot scenario evaluation of one trained run (scripts/transfer_eval.py, on its checkpoint), then
    its pseudo-scenarios: `latents` (scripts/dump_latents.py) and `adaptation` (fine-tuning on the transferability
    parts it fails, scripts/adapt.py)."""
    zero_shot = [s for s in scenarios if s not in PSEUDO_SCENARIOS]
    commands = [[sys.executable, str(ROOT / "scripts" / "transfer_eval.py"), str(run_dir), "--scenarios",
                 *zero_shot, "--trials", str(trials), "--no-progress"]] if zero_shot else []
    commands += [pseudo.command(run_dir, trials) for name, pseudo in PSEUDO_SCENARIOS.items() if name in scenarios]
    return commands


def scenario_done(folder: Path, scenario: str) -> bool:
    if scenario in PSEUDO_SCENARIOS:
        return (folder / PSEUDO_SCENARIOS[scenario].marker).exists()
    return (folder / "transfer" / scenario / "eval.csv").exists()


def scenarios_done(folder: Path, scenarios: list[str]) -> bool:
    return all(scenario_done(folder, s) for s in scenarios)


def finished(run_dir: Path, evaluation_only: bool, scenarios: list[str] = ()) -> bool:
    """A run is complete once its last file is written: eval.csv (evaluations) or summary.json (training,
    written after the final evaluation), and every requested scenario's eval.csv. Complete runs are only
    collected again, never rerun."""
    trained = (run_dir / ("eval.csv" if evaluation_only else "summary.json")).exists()
    return trained and scenarios_done(run_dir, list(scenarios))


def committed(results_dir: Path, evaluation_only: bool, scenarios: list[str] = ()) -> bool:
    """The run's files are already under results/ (e.g. committed by an earlier session whose outputs/
    are gone): it is skipped, so a sweep continues on a fresh machine."""
    return finished(results_dir, evaluation_only, scenarios) and (results_dir / "eval.csv").exists()


def logged_history(run_dir: Path) -> list[dict]:
    """The learning curve of a run stopped before it wrote history.json (written at the end of training), from
    its CSV logger: `logs/<name>/scalars/<key>.csv` rows `step,value`, merged by step into history rows."""
    by_step: dict[int, dict] = {}
    for scalars in sorted(run_dir.glob("logs/*/scalars")):
        for path in sorted(scalars.rglob("*.csv")):
            key = path.relative_to(scalars).with_suffix("").as_posix()  # e.g. train/success_rate
            with path.open(newline="") as f:
                for step, value in csv.reader(f):
                    by_step.setdefault(int(float(step)), {"env_steps": int(float(step))})[key] = float(value)
    return [by_step[step] for step in sorted(by_step)]


def collect(run_dir: Path, dest: Path) -> None:
    """Copy the small files of one finished run into `dest` (with its scenario tables, if any)."""
    dest.mkdir(parents=True, exist_ok=True)
    copy_matching(run_dir, dest, KEPT_FILES)
    copy_matching(run_dir / "transfer", dest / "transfer", ("*/eval.csv", "transfer.md"))
    copy_matching(run_dir / ADAPTATION, dest / ADAPTATION, ADAPTATION_FILES)
    copy_matching(run_dir / LATENTS, dest / LATENTS, ("*",))
    config = run_dir / ".hydra" / "config.yaml"
    if config.exists():
        shutil.copy2(config, dest / "config.yaml")
    history = run_dir / "history.json"
    rows = json.loads(history.read_text()) if history.exists() else logged_history(run_dir)
    if rows:
        keys = sorted({k for row in rows for k in row}, key=lambda k: (k != "env_steps", k))
        with (dest / "history.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=keys)
            writer.writeheader()
            writer.writerows(rows)


def committed_labels(results: Path, labels: list[str]) -> list[str]:
    """Every run of the experiment under `results/<name>/` with an eval.csv: those of the earlier merged file
    in its order, then this call's, then any other, so that calls on different runs (e.g. the baselines
    evaluated with different trial counts) add up to one experiment instead of replacing each other."""
    merged = results / "eval.csv"
    earlier = []
    if merged.exists():
        with merged.open(newline="") as f:
            earlier = list(dict.fromkeys(row["run"] for row in csv.DictReader(f) if row.get("run")))
    others = sorted(p.name for p in results.iterdir() if (p / "eval.csv").is_file()) if results.is_dir() else []
    present = set(others)
    return [label for label in dict.fromkeys([*earlier, *labels, *others]) if label in present]


def merge_eval(results: Path, labels: list[str]) -> Path:
    """`results/<name>/eval.csv`: every run's rows with a leading `run` column."""
    merged, header = [], None
    for label in labels:
        path = results / label / "eval.csv"
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            header = ["run", *reader.fieldnames]
            merged.extend({"run": label, **row} for row in reader)
    target = results / "eval.csv"
    with target.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=header)
        writer.writeheader()
        writer.writerows(merged)
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", help="experiment name: results/<name>/")
    kind = parser.add_mutually_exclusive_group(required=True)
    kind.add_argument("--seeds", type=int, nargs="+", help="train one run per seed (scripts/train.py)")
    kind.add_argument("--methods", nargs="+", help="evaluate one scripted policy per name (scripts/evaluate.py)")
    parser.add_argument("--jobs", type=int, default=1, help="runs at the same time (default 1)")
    parser.add_argument("--scenarios", nargs="+", default=[], metavar="SCENARIO",
                        help="training runs: zero-shot scenarios (scripts/transfer_eval.py) each run evaluates "
                             "before it counts as done: robustness transferability cross_domain, and adaptation "
                             f"(scripts/adapt.py: up to {ADAPT_EPISODES} fine-tuning episodes, until 100 %%, on "
                             f"the {ADAPT_MAX_PARTS} worst transferability parts under {100 * ADAPT_BELOW:.0f} %% zero-shot; "
                             f"needs transferability), latents "
                             f"(scripts/dump_latents.py: {LATENT_EPISODES} episodes per part, for Fig. 4.6)")
    parser.add_argument("--scenario-trials", type=int, default=100, help="trials per scenario cell (default 100)")
    parser.add_argument("--adaptation-seeds", type=int, nargs="+", default=None, metavar="SEED",
                        help="with the adaptation scenario: only the runs of these seeds adapt (default: every "
                             "seed; seeds not in --seeds are ignored)")
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    args = parser.parse_args(argv[:split])
    args.overrides = argv[split + 1:]  # hydra overrides shared by every run
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.scenarios and args.methods:
        parser.error("--scenarios evaluates trained runs' checkpoints; the scripted --methods have none")
    from peginsert.pipelines.transfer import SCENARIOS

    unknown = sorted(set(args.scenarios) - set(SCENARIOS) - set(PSEUDO_SCENARIOS))
    if unknown:
        parser.error(f"unknown scenario(s) {unknown}; choose from {sorted([*SCENARIOS, *PSEUDO_SCENARIOS])}")
    if ADAPTATION in args.scenarios and "transferability" not in args.scenarios:
        parser.error("the adaptation scenario fine-tunes on the parts the run fails in transferability: "
                     "add transferability to --scenarios")
    if args.adaptation_seeds is not None and ADAPTATION not in args.scenarios:
        parser.error(f"--adaptation-seeds {args.adaptation_seeds} picks the runs that take the adaptation scenario: "
                     "add adaptation to --scenarios")
    runs = run_commands(args.name, args)
    results = ROOT / "results" / args.name
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    evaluation_only = bool(args.methods)
    adapting = {f"seed{s}" for s in (args.seeds if args.adaptation_seeds is None else args.adaptation_seeds)} \
        if args.seeds else set()
    run_scenarios = {label: [s for s in args.scenarios if s != ADAPTATION or label in adapting]
                     for label, _, _ in runs}
    kept = [run for run in runs if committed(results / run[0], evaluation_only, run_scenarios[run[0]])]
    for label, _, _ in kept:
        print(f"[{args.name}] {label} already in {results / label}: skipped", flush=True)
    done = [run for run in runs if run not in kept and finished(run[2], evaluation_only, run_scenarios[run[0]])]
    for label, _, run_dir in done:
        collect(run_dir, results / label)
        print(f"[{args.name}] {label} already complete -> {results / label}", flush=True)
    # each pending run is a queue of commands run one after the other in one job slot
    pending = []
    for label, cmd, run_dir in runs:
        if (label, cmd, run_dir) in kept or (label, cmd, run_dir) in done:
            continue
        if finished(run_dir, evaluation_only):  # trained earlier, scenarios missing: what exists is kept now
            collect(run_dir, results / label)
        elif finished(results / label, evaluation_only):
            lost = ", ".join(s for s in run_scenarios[label] if not scenario_done(results / label, s)) or "eval.csv"
            print(f"[{args.name}] {label}: results/ holds its training but not {lost}, "
                  f"and its checkpoint is gone ({run_dir} has no finished run): it trains again, and the new "
                  f"run's files replace the committed ones as each step ends", flush=True)
        steps = [] if finished(run_dir, evaluation_only) else [cmd]
        scenarios = run_scenarios[label]
        if scenarios:
            # only the missing ones (transfer.md is rebuilt from every scenario's eval.csv)
            todo = [s for s in scenarios if not scenario_done(run_dir, s)]
            steps += scenario_commands(run_dir, todo, args.scenario_trials)
        pending.append((label, run_dir, steps))
    active, failed = [], []
    start = time.time()

    def launch(label: str, run_dir: Path, steps: list[list[str]]) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        log = (run_dir / "experiment.log").open("a")
        print(f"[{args.name}] start {label}: {' '.join(steps[0])}", flush=True)
        proc = subprocess.Popen(steps[0], cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        active.append((label, run_dir, steps[1:], proc, log))

    while pending or active:
        while pending and len(active) < args.jobs:
            launch(*pending.pop(0))
        time.sleep(POLL_S)
        for item in list(active):
            label, run_dir, rest, proc, log = item
            if proc.poll() is None:
                continue
            active.remove(item)
            log.close()
            minutes = (time.time() - start) / 60
            if proc.returncode != 0:
                failed.append(label)
                print(f"[{args.name}] {label} FAILED (exit {proc.returncode}) after {minutes:.1f} min; "
                      f"see {run_dir / 'experiment.log'}", flush=True)
                continue
            if rest:  # what is finished reaches results/ now: a session that ends mid-run keeps it
                collect(run_dir, results / label)
                launch(label, run_dir, rest)
                continue
            collect(run_dir, results / label)
            print(f"[{args.name}] {label} done after {minutes:.1f} min -> {results / label}", flush=True)
    if failed:
        sys.exit(f"[{args.name}] runs failed: {failed}; rerun the same command to resume them")
    labels = committed_labels(results, [label for label, _, _ in runs])
    print(f"[{args.name}] wrote {merge_eval(results, labels)} ({len(labels)} runs: {' '.join(labels)})")


if __name__ == "__main__":
    main()
