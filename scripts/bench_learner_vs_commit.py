"""bench_learner.py here against the same script at an earlier commit, in one run on the same machine state.

A timing is only comparable with a baseline measured beside it (other jobs, thermal state and oneDNN's kernel
choice all move absolute rates). This script checks the base commit out into a temporary git worktree, makes
its ``peginsert`` package importable from there (the package maps ``components``/``envs``/``pipelines`` of the
repo root, see pyproject.toml), and runs the two ``bench_learner.py --json`` in alternation, ``--rounds``
times each, so slow drift hits both alike. Per key it reports the median updates/s of each side and their
ratio (``ratio`` > 1: faster now), and the median and range of the per-round ratios (each round's two runs
ran back to back). On a shared host consecutive runs of the same code can differ by 2x: use several rounds.
The order within a round alternates (now, base; base, now; ...: ``round_order``), so a host whose load drifts
over the run, e.g. one settling after a job ended, does not favour the side that always runs second; use an
even number of rounds for a balanced design.

``--clock cpu`` times each side by its process' CPU time instead of the wall clock: ``time.perf_counter`` in the
tree's bench_learner.py reads ``time.process_time`` (both sides' scripts time with it, the base's unchanged), so
other jobs on the host, which cost this process wall time but no CPU time, barely move the rates; the cache and
memory-bandwidth contention they cause still does. For a host that is busy with training runs; with
``--threads 1`` the CPU time is the update's own compute plus the Python around it.

    python scripts/bench_learner_vs_commit.py --base 789cc3c --rounds 2 --out results/benchmarks/x.json \\
        --keys sac_state_updates_per_s sac_pixels_updates_per_s -- --channels cpu --threads 1

``--keys`` picks measurements (default: all of each side); each side runs those of them its script has, plus
the base keys that ``--pair`` names.

Keys that measure a different computation under the same name are mapped with ``--pair NOW=BASE`` (e.g.
``--pair mvdeepmdp_pixels_stopgrad_updates_per_s=mvdeepmdp_pixels_updates_per_s``: before the off-policy
core, the MVDeepMDP key measured the stop-gradient ELBO).

``--op-counts`` adds what timings on a noisy host cannot resolve: each side's measurements once more under
``torch.profiler`` (not timed), and per key the compute ops (``COMPUTE_OPS``: convolutions, matrix products,
LayerNorm, SiLU, softmax, with their backward; ~85 % of an update's CPU time) whose calls per update differ
between the two sides (``op_count_changes``: ``{op: [base, now]}``). Same counts: the same computation, whatever
the timings say. (Bookkeeping ops such as ``aten::item`` vary with the sampled batch and are left out.)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE_DIRS = ("components", "envs", "pipelines")


def package_root_for(tree: Path, root: Path) -> Path:
    """``root/peginsert/<dir>`` -> ``tree/<dir>``: the tree's code first on PYTHONPATH, whatever is installed."""
    (root / "peginsert").mkdir(parents=True)
    for name in PACKAGE_DIRS:
        (root / "peginsert" / name).symlink_to(tree / name, target_is_directory=True)
    return root


def measurements_of(tree: Path) -> set[str]:
    """The ``@measurement("key")`` names that ``tree``'s bench_learner.py registers."""
    return set(re.findall(r'@measurement\("([a-z0-9_]+)"\)', (tree / "scripts" / "bench_learner.py").read_text()))


def only_args(tree: Path, keys: list[str] | None) -> list[str]:
    if keys is None:
        return []
    known = [k for k in keys if k in measurements_of(tree)]
    if not known:
        raise SystemExit(f"none of --keys {keys} is measured by {tree}/scripts/bench_learner.py")
    return ["--only", *known]


class _CPUClockTime:
    """The ``time`` module, with ``perf_counter`` reading this process' CPU time (``--clock cpu``)."""

    perf_counter = staticmethod(time.process_time)

    def __getattr__(self, name: str):
        return getattr(time, name)


def run_with_cpu_clock(tree: Path, bench_args: list[str]) -> None:
    """Run in a subprocess by :func:`run_bench`: the tree's bench_learner.py, its timer reading CPU time."""
    sys.path.insert(0, str(tree / "scripts"))
    import bench_learner

    bench_learner.time = _CPUClockTime()
    bench_learner.main(["--json", *bench_args])


def run_json(cmd: list[str], tree: Path, package_root: Path) -> dict:
    """``cmd`` in ``tree`` with ``package_root`` first on PYTHONPATH; its last stdout line, parsed as JSON."""
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(package_root), env.get("PYTHONPATH")]))
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed in {tree} (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_bench(tree: Path, package_root: Path, bench_args: list[str], clock: str = "wall") -> dict:
    cmd = [sys.executable, str(tree / "scripts" / "bench_learner.py"), "--json", *bench_args] if clock == "wall" \
        else [sys.executable, __file__, "--cpu-clock-tree", str(tree), "--", *bench_args]
    return run_json(cmd, tree, package_root)


COMPUTE_OPS = ("aten::convolution", "aten::convolution_backward", "aten::addmm", "aten::mm", "aten::bmm",
               "aten::native_layer_norm", "aten::native_layer_norm_backward", "aten::silu", "aten::silu_backward",
               "aten::_softmax", "aten::_softmax_backward_data")


def profile_op_counts(tree: Path, bench_args: list[str]) -> dict[str, dict[str, float]]:
    """Run in a subprocess by :func:`run_op_counts`: the tree's bench_learner.py measurements, each one's update
    loop (warm-up included) under the profiler; {key: {compute op: calls per update}}."""
    import torch
    from torch.profiler import ProfilerActivity, profile

    sys.path.insert(0, str(tree / "scripts"))
    import bench_learner

    args = bench_learner.parse_args(bench_args)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    ctx = bench_learner.make_context(args)
    counts: dict[str, float] = {}

    timed_updates = bench_learner.time_updates

    def profiled_updates(ctx, update) -> float:  # the tree's own update loop, warm-up included, under the profiler
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            rate = timed_updates(ctx, update)
        n = ctx.args.warmup + ctx.args.updates
        counts.update({e.key: e.count / n for e in prof.key_averages() if e.key in COMPUTE_OPS})
        return rate

    bench_learner.time_updates = profiled_updates
    out = {}
    for key, fn in bench_learner.MEASUREMENTS.items():
        if args.only is None or key in args.only:
            counts.clear()
            fn(ctx)
            out[key] = dict(counts)
    return out


def run_op_counts(tree: Path, package_root: Path, bench_args: list[str]) -> dict[str, dict[str, float]]:
    return run_json([sys.executable, __file__, "--profile-tree", str(tree), "--", *bench_args], tree, package_root)


def round_order(labels: list[str], round_index: int) -> list[str]:
    """The sides' order in round ``round_index`` (from 0): as given in even rounds, reversed in odd ones."""
    return list(labels) if round_index % 2 == 0 else list(reversed(labels))


def op_count_changes(now: dict[str, dict[str, float]], base: dict[str, dict[str, float]],
                     pairs: dict[str, str]) -> dict[str, dict[str, list[float]]]:
    """Per key, {op: [calls per update at base, now]} for every op whose count differs (absent: 0)."""
    out = {}
    for key, ops in now.items():
        other = base.get(pairs.get(key, key))
        if other is not None:
            out[key] = {op: [other.get(op, 0.0), ops.get(op, 0.0)] for op in sorted(ops.keys() | other.keys())
                        if ops.get(op, 0.0) != other.get(op, 0.0)}
    return out


def compare(now: list[dict], base: list[dict], pairs: dict[str, str]) -> dict[str, dict]:
    out = {}
    for key in now[0]:
        base_key = pairs.get(key, key)
        if not key.endswith("_updates_per_s") or base_key not in base[0]:
            continue
        a = statistics.median(r[key] for r in now)
        b = statistics.median(r[base_key] for r in base)
        # round i's now/base: the two ran back to back, so a slow minute of the host hits both
        paired = sorted(x[key] / y[base_key] for x, y in zip(now, base))
        out[key] = {"now": round(a, 4), "base": round(b, 4), "base_key": base_key, "ratio": round(a / b, 3),
                    "paired_ratio_median": round(statistics.median(paired), 3),
                    "paired_ratio_range": [round(paired[0], 3), round(paired[-1], 3)]}
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", default=None, help="git commit (or ref) to compare against (required)")
    p.add_argument("--rounds", type=int, default=2, help="runs of each side; the order within a round alternates")
    p.add_argument("--pair", action="append", default=[], metavar="NOW=BASE", help="key now = key at base")
    p.add_argument("--out", type=Path, default=None, help="write the JSON here")
    p.add_argument("--keys", nargs="+", default=None, help="measurements to run (default: all)")
    p.add_argument("--op-counts", action="store_true", help="also profile each side once: op_count_changes")
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                   help="time the updates by the wall clock or by the bench process' CPU time (busy host)")
    p.add_argument("--profile-tree", type=Path, default=None, help=argparse.SUPPRESS)  # run_op_counts' subprocess
    p.add_argument("--cpu-clock-tree", type=Path, default=None, help=argparse.SUPPRESS)  # run_bench's, --clock cpu
    p.add_argument("bench_args", nargs="*", help="arguments for bench_learner.py (after --)")
    args = p.parse_args(argv)
    if args.profile_tree is not None:
        print(json.dumps(profile_op_counts(args.profile_tree, args.bench_args)))
        return {}
    if args.cpu_clock_tree is not None:
        run_with_cpu_clock(args.cpu_clock_tree, args.bench_args)
        return {}
    if args.base is None:
        p.error("--base is required: the commit to compare against")
    if args.rounds < 1:
        p.error(f"--rounds must be >= 1, got {args.rounds}")
    pairs = {}
    for item in args.pair:
        if item.count("=") != 1:
            p.error(f"--pair takes NOW=BASE, got {item!r}")
        k, v = item.split("=")
        pairs[k] = v
    commit = subprocess.run(["git", "rev-parse", "--verify", f"{args.base}^{{commit}}"], cwd=REPO,
                            capture_output=True, text=True)
    if commit.returncode != 0:
        p.error(f"--base {args.base!r} is not a commit of {REPO}: {commit.stderr.strip()}")
    base_commit = commit.stdout.strip()
    load_before = os.getloadavg()  # other jobs on the machine slow both sides alike, but say so
    with tempfile.TemporaryDirectory(prefix="bench_base_") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), base_commit], cwd=REPO, check=True,
                       capture_output=True)
        try:
            base_keys = None if args.keys is None else [pairs.get(k, k) for k in args.keys]
            sides = {"now": (REPO, package_root_for(REPO, Path(tmp) / "pkg_now"), only_args(REPO, args.keys)),
                     "base": (tree, package_root_for(tree, Path(tmp) / "pkg_base"), only_args(tree, base_keys))}
            runs: dict[str, list[dict]] = {label: [] for label in sides}
            orders = [round_order(list(sides), i) for i in range(args.rounds)]
            for i, order in enumerate(orders):
                for label in order:
                    where, pkg, only = sides[label]
                    print(f"# round {i + 1}/{args.rounds}: {label}", file=sys.stderr, flush=True)
                    runs[label].append(run_bench(where, pkg, [*args.bench_args, *only], args.clock))
            ops = {label: run_op_counts(where, pkg, [*args.bench_args, *only])
                   for label, (where, pkg, only) in sides.items()} if args.op_counts else None
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=REPO, capture_output=True)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                                capture_output=True, text=True).stdout.strip())
    result = {"head": head, "head_has_uncommitted_changes": dirty, "base": base_commit, "rounds": args.rounds, "clock": args.clock,
              "round_orders": orders,
              "loadavg_1min_before_after": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
              "bench_args": args.bench_args,
              "keys": compare(runs["now"], runs["base"], pairs), "now_runs": runs["now"], "base_runs": runs["base"]}
    if ops is not None:
        result["op_count_changes"] = op_count_changes(ops["now"], ops["base"], pairs)
    text = json.dumps(result, indent=1)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(json.dumps(result["keys"]))
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
