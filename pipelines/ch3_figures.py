"""Chapter 3 qualitative figures: the baselines' search paths (Fig. 3.12), agent trajectories from
40 mm above the target (Fig. 3.14) and the wrench band plot over those attempts (Fig. 3.15).

Collection and plotting are separate. `collect_rollouts` runs N episodes of a policy in one env and
returns a `Rollouts` of arrays, `[N, T, 6]` with T = max_steps + 1: index 0 is the observation after
reset, index k the observation after step k, NaN after the episode's end. Poses are the `pose`
observation (x, y, z [mm], roll, pitch, yaw [deg] of the TCP relative to the programmed insertion
pose: z = 0 is the part seated, z = z_init + seat_depth at the start), wrenches the filtered `wrench`
observation (N, N mm, tool frame). Episode i is seeded like trial i of the evaluation harness
(`evaluation.trial_seed`), so rollouts are reproducible. The thesis recorded at 250 Hz; here one
sample per agent step (10 Hz), which is what the agent sees.

A policy comes from a factory `factory(env) -> policy` (the evaluation harness' convention):
`baseline_factory(name)` for a scripted baseline (its `configs/policy/<name>.yaml`, or the class of
`peginsert.components.baselines`), `run_policy_factory(run_dir)` for a trained run (its checkpoint and
config, as `scripts/transfer_eval.py` loads them).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from peginsert.pipelines.evaluation import baseline_kwargs_from_env, display_name, trial_seed

__all__ = ["BASELINES", "OPTIONAL_BASELINES", "Rollouts", "available_baselines", "baseline_factory",
           "align_end", "collect_rollouts", "plot_search_paths", "plot_trajectories", "plot_wrench_bands",
           "run_policy_factory", "search_paths"]

#: Fig. 3.12 methods in plotting order; the optional ones are skipped when the code base lacks them.
BASELINES = ("straight_down", "random_search", "spiral_search", "pose_servo")
OPTIONAL_BASELINES = ("pose_servo",)
POLICY_CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "policy"
WRENCH_LABELS = ("$F_x$ [N]", "$F_y$ [N]", "$F_z$ [N]", "$T_x$ [N mm]", "$T_y$ [N mm]", "$T_z$ [N mm]")


@dataclasses.dataclass
class Rollouts:
    """N recorded episodes (arrays padded with NaN after each episode's last observation)."""

    pose: np.ndarray      # [N, T, 6] float64
    wrench: np.ndarray    # [N, T, 6] float64
    success: np.ndarray   # [N] bool
    steps: np.ndarray     # [N] int: actions taken; pose[i, :steps[i] + 1] is valid
    seeds: np.ndarray     # [N] int: the reset seed of each episode
    part: str = ""
    board: str = ""
    z_init_mm: float = math.nan
    seat_depth_mm: float = math.nan
    l_xy_mm: float = math.nan
    l_psi_deg: float = math.nan

    def __len__(self) -> int:
        return int(self.pose.shape[0])

    def save(self, path: str | Path) -> Path:
        """Compressed .npz (float32 arrays; small enough for results/)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in
                ("pose", "wrench", "success", "steps", "seeds")}
        np.savez_compressed(path, pose=self.pose.astype(np.float32), wrench=self.wrench.astype(np.float32),
                            success=self.success, steps=self.steps, seeds=self.seeds,
                            **{k: np.asarray(v) for k, v in meta.items()})
        return path

    @classmethod
    def load(cls, path: str | Path) -> Rollouts:
        with np.load(path) as data:
            kwargs = {k: data[k] for k in data.files}
        for k in ("pose", "wrench"):
            kwargs[k] = kwargs[k].astype(np.float64)
        for k in ("part", "board"):
            kwargs[k] = str(kwargs[k])
        for k in ("z_init_mm", "seat_depth_mm", "l_xy_mm", "l_psi_deg"):
            kwargs[k] = float(kwargs[k])
        return cls(**kwargs)


# --- policies -------------------------------------------------------------------------------------------
def _class_name(name: str) -> str:
    return "".join(w.capitalize() for w in name.split("_"))


def available_baselines(names: Sequence[str] = BASELINES) -> list[str]:
    """The names among `names` that have a policy config or a class in `peginsert.components.baselines`."""
    from peginsert.components import baselines

    return [n for n in names if (POLICY_CONFIGS / f"{n}.yaml").exists() or hasattr(baselines, _class_name(n))]


def baseline_factory(name: str) -> Callable[[Any], Any]:
    """`factory(env) -> policy` of a scripted baseline: `configs/policy/<name>.yaml` (the evaluated
    settings) when present, else `peginsert.components.baselines.<CamelName>` with its defaults; the
    env's action limits and z stiffness are passed as `scripts/evaluate.py` does."""
    config = POLICY_CONFIGS / f"{name}.yaml"
    if config.exists():
        from hydra.utils import instantiate
        from omegaconf import OmegaConf

        cfg = OmegaConf.load(config)

        def from_config(env):
            extra = {k: v for k, v in baseline_kwargs_from_env(env).items() if k not in cfg}
            policy = instantiate(cfg, **extra)
            return policy() if callable(policy) and not hasattr(policy, "forward") else policy

        return from_config
    from peginsert.components import baselines

    cls = getattr(baselines, _class_name(name), None)
    if cls is None:
        raise ValueError(f"unknown baseline {name!r}: no {config} and no peginsert.components.baselines."
                         f"{_class_name(name)}")

    def from_class(env):
        params = inspect.signature(cls).parameters
        takes_all = any(p.kind is p.VAR_KEYWORD for p in params.values())
        return cls(**{k: v for k, v in baseline_kwargs_from_env(env).items() if takes_all or k in params})

    return from_class


def run_policy_factory(run: str | Path) -> tuple[Callable[[Any], Any], dict[str, Any]]:
    """(factory, env kwargs) of a trained run directory (or its checkpoint file): the deterministic
    evaluation policy (`pipelines/sac.py` / `pipelines/mvdeepmdp.py` `load_policy`) and the observation
    settings of its training env (cameras, image size, grasp noise) for `collect_rollouts(env_kwargs=)`."""
    from peginsert.pipelines.transfer import eval_env_kwargs, load_run_config, load_trained_policy

    cfg, checkpoint = load_run_config(run)
    policy = load_trained_policy(cfg, checkpoint)
    policy.eval()
    return (lambda env: policy), eval_env_kwargs(cfg)


# --- collection -----------------------------------------------------------------------------------------
def collect_rollouts(policy_factory: Callable[[Any], Any], episodes: int, *, part: str = "part1",
                     board: str | None = "pcb1", test_case: int | None = None, seed: int = 0,
                     env_kwargs: Mapping[str, Any] | None = None, progress: bool = False) -> Rollouts:
    """Run `episodes` episodes of `policy_factory(env)` and record pose and wrench at every step.

    The env is `make_env(part, board, test_case, seed, **env_kwargs)` (pixels off unless env_kwargs says
    otherwise; overrides such as `z_init_mm=40.0`, `l_xy_mm`, `l_psi_deg` or `max_steps` go in
    env_kwargs) wrapped in TorchRL's `InitTracker`, as in the evaluation harness."""
    from torchrl.envs import InitTracker, TransformedEnv
    from tqdm.auto import tqdm

    from peginsert.envs import make_env

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env_kwargs = dict(env_kwargs or {})
    clash = sorted({"part", "board", "test_case", "seed"} & set(env_kwargs))
    if clash:
        raise ValueError(f"env_kwargs must not set {clash}: pass them as arguments")
    env_kwargs.setdefault("pixels", False)
    base = make_env(part=part, board=board, test_case=test_case, seed=seed, **env_kwargs)
    settings = base.settings
    max_steps = int(settings.mdp.max_steps)
    env = TransformedEnv(base, InitTracker())
    policy = policy_factory(env)
    horizon = max_steps + 1
    pose = np.full((episodes, horizon, 6), np.nan)
    wrench = np.full((episodes, horizon, 6), np.nan)
    success = np.zeros(episodes, dtype=bool)
    steps = np.zeros(episodes, dtype=np.int64)
    seeds = np.array([trial_seed(seed, settings.part.name, settings.board.name, test_case or 0, i)
                      for i in range(episodes)], dtype=np.int64)
    try:
        with torch.no_grad():
            for i in tqdm(range(episodes), desc="rollouts", disable=not progress, dynamic_ncols=True):
                env.set_seed(int(seeds[i]), static_seed=True)
                if hasattr(policy, "reset"):
                    policy.reset(seed=int(seeds[i]))
                td = env.reset()
                pose[i, 0], wrench[i, 0] = td.get("pose").double().numpy(), td.get("wrench").double().numpy()
                for step in range(1, max_steps + 1):
                    td = env.step(policy(td))
                    nxt = td.get("next")
                    pose[i, step] = nxt.get("pose").double().numpy()
                    wrench[i, step] = nxt.get("wrench").double().numpy()
                    steps[i] = step
                    if bool(nxt.get("success").any()):
                        success[i] = True
                        break
                    if bool(nxt.get("done").any()):
                        break
                    td = nxt
    finally:
        env.close()
    return Rollouts(pose=pose, wrench=wrench, success=success, steps=steps, seeds=seeds,
                    part=settings.part.name, board=settings.board.name, z_init_mm=float(settings.mdp.z_init_mm),
                    seat_depth_mm=float(settings.part.seat_depth), l_xy_mm=float(settings.mdp.l_xy_mm),
                    l_psi_deg=float(settings.mdp.l_psi_deg))


def search_paths(methods: Sequence[str] = BASELINES, *, part: str = "part1", board: str | None = "pcb1",
                 test_case: int | None = 1, seed: int = 0, max_steps: int | None = 200,
                 env_kwargs: Mapping[str, Any] | None = None) -> dict[str, Rollouts]:
    """Fig. 3.12: one episode per scripted baseline (thesis: 200 time steps; `max_steps=None` keeps the
    env's 100). Names in `OPTIONAL_BASELINES` missing from the code base are skipped with a warning."""
    env_kwargs = dict(env_kwargs or {})
    if max_steps is not None:
        env_kwargs["max_steps"] = int(max_steps)
    present = set(available_baselines(methods))
    out = {}
    for name in methods:
        if name not in present:
            if name in OPTIONAL_BASELINES:
                warnings.warn(f"baseline {name!r} is not available here; left out of the search-path figure",
                              stacklevel=2)
                continue
            raise ValueError(f"unknown baseline {name!r}; available: {available_baselines()}")
        out[name] = collect_rollouts(baseline_factory(name), 1, part=part, board=board, test_case=test_case,
                                     seed=seed, env_kwargs=env_kwargs)
    return out


# --- plots ----------------------------------------------------------------------------------------------
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    _pyplot().close(fig)
    return path


def _valid(r: Rollouts, i: int) -> np.ndarray:
    return r.pose[i, : int(r.steps[i]) + 1]


def plot_search_paths(paths: Mapping[str, Rollouts], path: str | Path) -> Path:
    """Fig. 3.12: top view of the tool xy path of each baseline (one panel per method, same scale)."""
    plt = _pyplot()
    if not paths:
        raise ValueError("no search paths to plot")
    fig, axes = plt.subplots(1, len(paths), figsize=(4.2 * len(paths), 4.4), squeeze=False)
    xy = np.concatenate([_valid(r, 0)[:, :2] for r in paths.values()])
    half = max(1.0, float(np.nanmax(np.abs(xy))) * 1.1)
    for ax, (name, r) in zip(axes[0], paths.items(), strict=True):
        p = _valid(r, 0)
        ax.plot(p[:, 0], p[:, 1], "-", lw=1.0, color="tab:blue")
        ax.plot(p[0, 0], p[0, 1], "o", color="tab:green", label="start")
        ax.plot(p[-1, 0], p[-1, 1], "s", color="tab:red" if not r.success[0] else "tab:orange",
                label="end (" + ("seated" if r.success[0] else "not seated") + ")")
        ax.plot(0.0, 0.0, "k+", ms=12, label="target")
        ax.set_title(f"{display_name(name)} ({int(r.steps[0])} steps)")
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small", loc="upper right")
    axes[0, 0].set_ylabel("y [mm]")
    first = next(iter(paths.values()))
    fig.suptitle(f"Search paths, {first.part} / {first.board}, top view")
    fig.tight_layout()
    return _save(fig, path)


def plot_trajectories(r: Rollouts, path: str | Path, title: str | None = None) -> Path:
    """Fig. 3.14: every episode's TCP path in 3D (left) and top view (right); successful attempts in
    blue, the others in red."""
    plt = _pyplot()
    fig = plt.figure(figsize=(12, 5.2))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    for i in range(len(r)):
        p = _valid(r, i)
        style = {"color": "tab:blue" if r.success[i] else "tab:red", "lw": 0.7, "alpha": 0.6}
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], **style)
        ax2.plot(p[:, 0], p[:, 1], **style)
        ax2.plot(p[0, 0], p[0, 1], ".", color="tab:green", ms=3)
    ax3.scatter([0.0], [0.0], [0.0], color="k", marker="x", s=40)
    ax2.plot(0.0, 0.0, "k+", ms=12)
    ax3.set_xlabel("x [mm]")
    ax3.set_ylabel("y [mm]")
    ax3.set_zlabel("z [mm]")
    ax2.set_xlabel("x [mm]")
    ax2.set_ylabel("y [mm]")
    ax2.set_aspect("equal")
    ax2.grid(alpha=0.3)
    n_ok = int(r.success.sum())
    fig.suptitle(title or f"{len(r)} attempts from z_init = {r.z_init_mm:g} mm, {r.part} / {r.board}, "
                 f"l_xy {r.l_xy_mm:g} mm, l_psi {r.l_psi_deg:g} deg: {n_ok} seated (blue), "
                 f"{len(r) - n_ok} not (red)", fontsize="medium")
    fig.tight_layout()
    return _save(fig, path)


def _band(values: np.ndarray, lo: float, hi: float):
    """Per column of [N, T]: (median, lo, hi percentiles, count), NaN where no episode has a value."""
    count = np.sum(~np.isnan(values), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
        q = np.nanpercentile(values, [50.0, lo, hi], axis=0)
    return q[0], q[1], q[2], count


def align_end(values: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """[N, T, ...] recorded from the reset -> aligned on each episode's last observation (index T - 1),
    NaN before the episode's start."""
    out = np.full_like(values, np.nan)
    horizon = values.shape[1]
    for i, n in enumerate(np.asarray(steps, dtype=int)):
        out[i, horizon - 1 - n:] = values[i, : n + 1]
    return out


def plot_wrench_bands(r: Rollouts, path: str | Path, percentiles: tuple[float, float] = (5.0, 95.0),
                      min_episodes: int = 1, align: str = "start", title: str | None = None) -> Path:
    """Fig. 3.15: Fx, Fy, Fz, Tx, Ty, Tz against the time step, median and `percentiles` band over all
    attempts and over the successful ones (a step is drawn where at least `min_episodes` are running).

    `align="start"`: x = steps since the reset; `align="end"`: x = steps before each episode's end, so
    the contact phase of attempts of different lengths lines up (the thesis truncated its 250 Hz data
    to the last 10 mm for the same reason)."""
    if align not in ("start", "end"):
        raise ValueError(f"align must be 'start' or 'end', got {align!r}")
    plt = _pyplot()
    lo, hi = percentiles
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    horizon = r.wrench.shape[1]
    wrench = r.wrench if align == "start" else align_end(r.wrench, r.steps)
    steps = np.arange(horizon) if align == "start" else np.arange(horizon) - (horizon - 1)
    groups = [("all", np.ones(len(r), dtype=bool), "tab:gray"), ("successful", r.success, "tab:blue")]
    for k, ax in enumerate(axes.flat):
        for label, mask, color in groups:
            if not mask.any():
                continue
            med, qlo, qhi, count = _band(wrench[mask, :, k], lo, hi)
            keep = count >= min_episodes
            x = np.where(keep, steps, np.nan)
            ax.fill_between(steps, np.where(keep, qlo, np.nan), np.where(keep, qhi, np.nan), color=color,
                            alpha=0.25, lw=0)
            ax.plot(x, np.where(keep, med, np.nan), color=color, lw=1.5,
                    label=f"{label} ({int(mask.sum())}): median, {lo:g}-{hi:g} %")
        ax.set_ylabel(WRENCH_LABELS[k])
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time step (0.1 s)" if align == "start" else "time steps before the episode's end (0.1 s)")
    axes[0, 0].legend(fontsize="x-small")
    fig.suptitle(title or f"Wrench over {len(r)} attempts from z_init = {r.z_init_mm:g} mm, {r.part} / {r.board}",
                 fontsize="medium")
    fig.tight_layout()
    return _save(fig, path)
