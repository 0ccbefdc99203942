"""Joint latents of trained MVDeepMDP runs on several parts, and their t-SNE (thesis Fig. 4.6).

    python scripts/dump_latents.py RUN_DIR --parts part1 part2 part3 part4 part5 part6 part7 \
        --episodes 5 --out outputs/latents
    python scripts/dump_latents.py RUN_GPOE RUN_POE RUN_MOE RUN_NAIVE --out outputs/latents   # one panel each

For every run (checkpoints/last.pt + .hydra/config.yaml) the deterministic policy is rolled out on
each part (its default board, test case `--test-case`, trial seeds of the evaluation harness) and
the fused posterior mean z_joint = E[q(z^joint | X_t)] of every step is stored with its part label in
`<out>/latents_<label>.npz` (arrays z_joint [N, D], part [N], episode [N], step [N], success [N]:
whether that step's episode succeeded). `<out>/tsne.png` has one t-SNE panel per run (scikit-learn
TSNE, PCA init), points coloured by part. `<label>` is the run's fusion name (or --labels).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

import numpy as np  # noqa: E402
import torch  # noqa: E402

DEFAULT_PARTS = tuple(f"part{i}" for i in range(1, 8))


def collect_latents(run: str | Path, parts: Sequence[str] = DEFAULT_PARTS, *, episodes: int = 3,
                    max_steps: int | None = None, test_case: int = 1, seed: int = 0) -> dict[str, np.ndarray]:
    """Roll out the run's policy; returns the arrays stored in the npz (see module doc)."""
    from tensordict.nn import InteractionType, set_interaction_type

    from peginsert.envs import make_env
    from peginsert.pipelines.evaluation import trial_seed
    from peginsert.pipelines.mvdeepmdp import load_policy
    from peginsert.pipelines.transfer import eval_env_kwargs, load_run_config

    cfg, checkpoint = load_run_config(run)
    if not str(cfg.pipeline.entry).startswith("peginsert.pipelines.mvdeepmdp"):
        raise ValueError(f"{run} is a {cfg.pipeline.entry} run: latents need an MVDeepMDP checkpoint")
    torch.set_num_threads(int(cfg.get("threads", 1)))
    policy, model = load_policy(cfg, checkpoint)
    out: dict[str, list] = {"z_joint": [], "part": [], "episode": [], "step": [], "success": []}
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        for part in parts:
            env = make_env(part=part, board=None, test_case=test_case, seed=seed, **eval_env_kwargs(cfg))
            settings = env.settings
            limit = settings.mdp.max_steps if max_steps is None else int(max_steps)
            for ep in range(episodes):
                env.set_seed(trial_seed(seed, settings.part.name, settings.board.name, test_case, ep),
                             static_seed=True)
                td = env.reset()
                first = len(out["step"])
                success = False
                for step in range(limit):
                    obs = policy.transform(td) if policy.transform is not None else td
                    out["z_joint"].append(model.encode(obs, sample=False).z_joint.cpu().numpy())
                    out["part"].append(part)
                    out["episode"].append(ep)
                    out["step"].append(step)
                    td = env.step(policy(td))
                    nxt = td.get("next")
                    success = bool(nxt.get("success").any())
                    if bool(nxt.get("done").any()):
                        break
                    td = nxt
                out["success"].extend([success] * (len(out["step"]) - first))
            env.close()
    return {"z_joint": np.stack(out["z_joint"]).astype(np.float32), "part": np.asarray(out["part"]),
            "episode": np.asarray(out["episode"], dtype=np.int64), "step": np.asarray(out["step"], dtype=np.int64),
            "success": np.asarray(out["success"], dtype=bool)}


def tsne_embedding(z: np.ndarray, *, perplexity: float = 30.0, seed: int = 0) -> np.ndarray:
    """2-D t-SNE of `z` [N, D] (perplexity clipped below N, as scikit-learn requires)."""
    from sklearn.manifold import TSNE

    n = len(z)
    if n < 3:
        raise ValueError(f"t-SNE needs at least 3 points, got {n}")
    perplexity = float(min(perplexity, max(1.0, (n - 1) / 3.0)))
    return TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(z)


def plot_tsne(panels: dict[str, dict[str, np.ndarray]], path: str | Path, *, perplexity: float = 30.0,
              seed: int = 0) -> Path:
    """One t-SNE panel per label ({label: arrays of `collect_latents`}), points coloured by part."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from peginsert.envs.catalogue import catalogue_order

    parts = sorted({str(p) for data in panels.values() for p in data["part"]}, key=catalogue_order)
    colours = {p: plt.cm.tab10(i % 10) for i, p in enumerate(parts)}
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.2), squeeze=False)
    for ax, (label, data) in zip(axes[0], panels.items()):
        xy = tsne_embedding(data["z_joint"], perplexity=perplexity, seed=seed)
        for p in parts:
            mask = data["part"] == p
            if mask.any():
                ax.scatter(xy[mask, 0], xy[mask, 1], s=6, alpha=0.7, color=colours[p], label=p)
        ax.set_title(label)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0][-1].legend(loc="best", fontsize=8, markerscale=2)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _label(run: str | Path) -> str:
    from peginsert.pipelines.transfer import load_run_config

    cfg = load_run_config(run)[0]
    return str((cfg.get("fusion") or {}).get("name") or cfg.pipeline.name)


def main(argv=None) -> dict[str, dict[str, np.ndarray]]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="MVDeepMDP run directories (or checkpoint files)")
    p.add_argument("--parts", nargs="+", default=list(DEFAULT_PARTS))
    p.add_argument("--episodes", type=int, default=3, help="episodes per part")
    p.add_argument("--max-steps", type=int, default=None, help="steps per episode (default: the MDP's limit)")
    p.add_argument("--test-case", type=int, default=1)
    p.add_argument("--perplexity", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--labels", nargs="+", default=None, help="one label per run (default: its fusion name)")
    p.add_argument("--out", default="outputs/latents")
    args = p.parse_args(argv)
    if args.labels is not None and len(args.labels) != len(args.runs):
        p.error("--labels needs one label per run")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    panels: dict[str, dict[str, np.ndarray]] = {}
    for i, run in enumerate(args.runs):
        label = args.labels[i] if args.labels else _label(run)
        while label in panels:
            label += "'"
        data = collect_latents(run, args.parts, episodes=args.episodes, max_steps=args.max_steps,
                               test_case=args.test_case, seed=args.seed)
        np.savez_compressed(out / f"latents_{label.replace('/', '_')}.npz", **data)
        panels[label] = data
        print(f"{run}: {len(data['z_joint'])} latents ({data['z_joint'].shape[1]}-d) on {args.parts}")
    path = plot_tsne(panels, out / "tsne.png", perplexity=args.perplexity, seed=args.seed)
    print(f"wrote {path}")
    return panels


if __name__ == "__main__":
    main()
