"""Latent states of trained runs on several parts, their part separation and t-SNE (thesis Fig. 4.6, §4.4.1).

For a run (checkpoints/last.pt + .hydra/config.yaml) the deterministic policy is rolled out on each part (its
default board, one test case, the trial seeds of the evaluation harness) and the latent the policy reads is
kept at every step: MVDeepMDP's fused posterior mean ``E[q(z^joint | X_t)]`` (key ``z_joint``), or the SAC
core's encoder output (``embedding``: DeepMDP's / DBC's projected latent, DrQ's / SVEA's / PAD's
concatenated embeddings). Arrays: latent [N, D] (float16 on disk), part [N], episode [N], step [N],
success [N] (whether that step's episode succeeded).

Part separation, a number beside the picture: the silhouette score of the part labels on the latents
(Euclidean, scikit-learn), in [-1, 1]; high = one cluster per part. The thesis reads gPoE's single,
unseparated cloud as shared, task-relevant features (Fig. 4.6), i.e. predicts a lower score for gPoE than for
the other fusions. Steps of one episode are near each other whatever the method, so compare scores between
methods on the same parts and episodes, not against 0.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictSequential
from torch import nn

DEFAULT_PARTS = tuple(f"part{i}" for i in range(1, 8))

ARRAYS = ("latent", "part", "episode", "step", "success")


def _sac_latent_policy(cfg, checkpoint):
    from peginsert.pipelines.env_factory import EvalPolicy, eval_transform
    from peginsert.pipelines.sac import load_agent

    modules, _ = load_agent(cfg, checkpoint)
    if modules.encoder is None:
        raise ValueError(f"{cfg.pipeline.name} is a state-only run: its heads read {modules.feature_keys}, "
                         "there is no learned latent to embed")
    # The collection policy keeps only the action keys; this one keeps the encoder's output too.
    return EvalPolicy(TensorDictSequential(modules.encoder, modules.actor), eval_transform(cfg)), modules.embedding_key


def _mvdeepmdp_latent_policy(cfg, checkpoint):
    from peginsert.pipelines.env_factory import EvalPolicy
    from peginsert.pipelines.mvdeepmdp import load_policy

    policy = load_policy(cfg, checkpoint)[0]
    latent = policy.policy.module[0]  # the MVDeepMDPPolicyModule: the fused posterior mean under DETERMINISTIC
    return EvalPolicy(TensorDictSequential(*policy.policy.module), policy.transform), latent.out_keys[0]


#: pipeline module (of `pipeline.entry`) -> loader(cfg, checkpoint) -> (deterministic policy that also
#: writes its latent, the latent's key)
LATENT_POLICIES: dict[str, Callable] = {
    "peginsert.pipelines.sac": _sac_latent_policy,
    "peginsert.pipelines.mvdeepmdp": _mvdeepmdp_latent_policy,
}


def _pipeline_module(cfg) -> str:
    return str(cfg.pipeline.entry).rsplit(".", 1)[0]


def load_latent_policy(cfg, checkpoint) -> tuple[nn.Module, str]:
    module = _pipeline_module(cfg)
    if module not in LATENT_POLICIES:
        raise ValueError(f"no latent reader for pipeline {cfg.pipeline.entry!r}; known: {sorted(LATENT_POLICIES)}")
    policy, key = LATENT_POLICIES[module](cfg, Path(checkpoint))
    policy.eval()
    return policy, key


def run_label(cfg) -> str:
    """A run's panel label: MVDeepMDP runs by their fusion (Fig. 4.6 compares fusions), others by their pipeline
    (every config carries a `fusion` group, which only MVDeepMDP reads)."""
    mvdeepmdp = _pipeline_module(cfg) == "peginsert.pipelines.mvdeepmdp"
    return str(cfg.fusion.name if mvdeepmdp else cfg.pipeline.name)


def collect_latents(run: str | Path, parts: Sequence[str] = DEFAULT_PARTS, *, episodes: int = 3,
                    max_steps: int | None = None, test_case: int = 1, seed: int = 0) -> dict[str, np.ndarray]:
    """Roll out the run's deterministic policy on every part; returns the arrays of the module doc."""
    from peginsert.envs import make_env
    from peginsert.pipelines.evaluation import trial_seed
    from peginsert.pipelines.transfer import eval_env_kwargs, load_run_config

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    cfg, checkpoint = load_run_config(run)
    torch.set_num_threads(int(cfg.get("threads", 1)))
    policy, key = load_latent_policy(cfg, checkpoint)
    out: dict[str, list] = {name: [] for name in ARRAYS}
    with torch.no_grad():
        for part in parts:
            env = make_env(part=part, board=None, test_case=test_case, seed=seed, **eval_env_kwargs(cfg))
            settings = env.settings
            limit = settings.mdp.max_steps if max_steps is None else int(max_steps)
            for ep in range(episodes):
                env.set_seed(trial_seed(seed, settings.part.name, settings.board.name, test_case, ep),
                             static_seed=True)
                td = env.reset()
                first, success = len(out["step"]), False
                for step in range(limit):
                    td = policy(td)
                    out["latent"].append(td.get(key).reshape(-1).cpu().numpy())
                    out["part"].append(part)
                    out["episode"].append(ep)
                    out["step"].append(step)
                    td = env.step(td)
                    nxt = td.get("next")
                    success = bool(nxt.get("success").any())
                    if bool(nxt.get("done").any()):
                        break
                    td = nxt
                out["success"].extend([success] * (len(out["step"]) - first))
            env.close()
    return {"latent": np.stack(out["latent"]).astype(np.float32), "part": np.asarray(out["part"]),
            "episode": np.asarray(out["episode"], dtype=np.int64), "step": np.asarray(out["step"], dtype=np.int64),
            "success": np.asarray(out["success"], dtype=bool)}


def save_latents(data: Mapping[str, np.ndarray], path: str | Path) -> Path:
    """npz with the latents in float16 (a seed's 7 parts x 2 episodes stay ~100 kB under results/)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **{**data, "latent": np.asarray(data["latent"], dtype=np.float16)})
    return path


def load_latents(path: str | Path) -> dict[str, np.ndarray]:
    with np.load(path) as f:
        missing = [name for name in ARRAYS if name not in f.files]
        if missing:
            raise ValueError(f"{path} is not a latents file: arrays {missing} missing (has {f.files})")
        data = {name: f[name] for name in ARRAYS}
    data["latent"] = data["latent"].astype(np.float32)
    return data


def part_separation(data: Mapping[str, np.ndarray]) -> float:
    """Silhouette score of the part labels on the latents (needs >= 2 parts, each with >= 2 points)."""
    from sklearn.metrics import silhouette_score

    labels = np.asarray(data["part"])
    names, counts = np.unique(labels, return_counts=True)
    if len(names) < 2 or counts.min() < 2:
        raise ValueError(f"part separation needs >= 2 parts with >= 2 latents each, got {dict(zip(names, counts))}")
    return float(silhouette_score(np.asarray(data["latent"], dtype=np.float64), labels, metric="euclidean"))


def tsne_embedding(z: np.ndarray, *, perplexity: float = 30.0, seed: int = 0) -> np.ndarray:
    """2-D t-SNE of `z` [N, D] (perplexity clipped below N, as scikit-learn requires)."""
    from sklearn.manifold import TSNE

    n = len(z)
    if n < 3:
        raise ValueError(f"t-SNE needs at least 3 points, got {n}")
    perplexity = float(min(perplexity, max(1.0, (n - 1) / 3.0)))
    return TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(z)


def plot_tsne(panels: Mapping[str, Mapping[str, np.ndarray]], path: str | Path, *, perplexity: float = 30.0,
              seed: int = 0, max_columns: int = 4) -> Path:
    """One t-SNE panel per label ({label: latents arrays}, `max_columns` per row), points coloured by part,
    the part separation (silhouette) in each title."""
    if not panels:
        raise ValueError("plot_tsne needs at least one panel")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from peginsert.envs.catalogue import catalogue_order
    from peginsert.pipelines.eval_report import save_figure

    parts = sorted({str(p) for data in panels.values() for p in data["part"]}, key=catalogue_order)
    colours = {p: plt.cm.tab10(i % 10) for i, p in enumerate(parts)}
    cols = min(len(panels), max_columns)
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.4 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for ax, (label, data) in zip(axes.flat, panels.items()):
        xy = tsne_embedding(np.asarray(data["latent"], dtype=np.float32), perplexity=perplexity, seed=seed)
        for p in parts:
            mask = data["part"] == p
            if mask.any():
                ax.scatter(xy[mask, 0], xy[mask, 1], s=6, alpha=0.7, color=colours[p], label=p)
        ax.set_title(f"{label}\nsilhouette {part_separation(data):.2f}", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    axes.flat[len(panels) - 1].legend(loc="best", fontsize=8, markerscale=2)
    return save_figure(fig, path)
