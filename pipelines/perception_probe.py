"""Can the cameras read what the pose hides? A supervised probe of the `realistic` cell.

In `realistic` the observed `pose` is relative to the *programmed* target, while insertion needs the tool's
pose relative to the *real* board, which differs by the hidden placement error (U(-2, 2) mm, U(-3, 3) deg).
Only the cameras can show that offset. This module measures, without RL, how well and after how many
gradient steps the representation learners' own camera encoder (the `mvdeepmdp_cpu` CNN, Adam 3e-4, batch
128) regresses the real offset (x, y, yaw) from training-distribution frames:

* `collect`: episodes of the training env (reset at the training disturbance, then random actions), one
  sample per agent step: both cameras, the observed pose, and the label `task.true_tool_pose` (simulation
  only; never an observation);
* `train_probe`: one regressor per input set (`pose`; `cameras`; `cameras+pose`; `cameras+pose` with DrQ's
  random shift), held-out RMSE per label after each of `eval_at` updates; the split is by episode;
* `train_frozen_probe`: the same head on the frozen camera encoders of a trained RL run (`camera_encoders_of`)
  or of a freshly initialised copy: what that representation already holds of the offset;
* `run`: all of it into `probe.csv`, `summary.json` and `curve.png` (frames cached by `load_or_collect`;
  with `resume`, an earlier call's rows stay and only what they lack is probed, `kept_rows`).

The reading: pose alone cannot beat the hidden error's own spread (the pose floor, e / sqrt(3): 1.15 mm and
1.73 deg for U(-2, 2) mm / U(-3, 3) deg); how far below it the camera probes get, and at which update count,
bounds what an RL encoder, trained by a noisier signal, can know within the same number of updates. (Chance,
the RMSE of predicting the mean, also holds the initial disturbance that the pose does show.)
"""

from __future__ import annotations

import copy
import csv
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn

from peginsert.envs.mdp import CAMERA_KEYS

__all__ = ["LABELS", "VARIANTS", "ProbeVariant", "camera_encoders_of", "collect", "embedding_spread", "fit", "frozen_features",
           "kept_rows", "load_or_collect", "modality_encoders_of", "pose_floor", "posterior_snr", "reinitialized", "run",
           "train_frozen_probe", "train_probe", "xy_rmse"]

LABELS = ("x_mm", "y_mm", "yaw_deg")  # the tool relative to the real board: what the pose does not show
DEAD_STD = 1e-3  # an embedding dimension whose std over the frames is under this is reported as constant


@dataclass(frozen=True)
class ProbeVariant:
    name: str
    cameras: tuple[str, ...]  # the camera keys it reads; () for none
    pose: bool
    shift_pad: int = 0  # DrQ's random shift of its cameras on every training batch (0: none)


VARIANTS = (ProbeVariant("pose", cameras=(), pose=True),
            ProbeVariant("cameras", cameras=CAMERA_KEYS, pose=False),
            ProbeVariant("cameras+pose", cameras=CAMERA_KEYS, pose=True),
            ProbeVariant("cameras+pose+shift", cameras=CAMERA_KEYS, pose=True, shift_pad=4),
            # one camera each: which view holds the offset (every trained RL encoder keeps camera 1 only)
            *(ProbeVariant(cam, cameras=(cam,), pose=False) for cam in CAMERA_KEYS))


def collect(env_kwargs: Mapping[str, Any], episodes: int, steps: int, *, seed: int = 0,
            progress: bool = False) -> dict[str, np.ndarray]:
    """`episodes` episodes of `make_env(**env_kwargs)`, the reset and up to `steps` random-action steps each.

    Returns arrays over samples: camera_0/1 uint8 [N, H, W, 3], pose float32 [N, 6], label float32 [N, 3]
    (`LABELS`), episode int64 [N]."""
    from tqdm import tqdm

    from peginsert.envs import make_env

    if episodes < 2 or steps < 0:
        raise ValueError(f"need episodes >= 2 (a train and a test split) and steps >= 0, got {episodes}, {steps}")
    env = make_env(seed=seed, **{**env_kwargs, "pixels": True})
    rng = np.random.default_rng(seed)
    low, high = env.action_spec.space.low.numpy(), env.action_spec.space.high.numpy()
    rows: dict[str, list] = {k: [] for k in (*CAMERA_KEYS, "pose", "label", "episode")}

    def record(td, episode):
        true = env.task.true_tool_pose(env.physics)
        rows["label"].append(np.array([true.position[0], true.position[1], true.rpy[2]], np.float32))
        rows["pose"].append(td["pose"].numpy().copy())
        for cam in CAMERA_KEYS:
            rows[cam].append(td[cam].numpy().copy())
        rows["episode"].append(episode)

    try:
        for episode in tqdm(range(episodes), desc="probe frames", disable=not progress):
            td = env.reset()
            record(td, episode)
            for _ in range(steps):
                td["action"] = torch.as_tensor(rng.uniform(low, high).astype(np.float32))
                td = env.step(td)["next"]
                if td["done"].item():
                    break
                record(td, episode)
    finally:
        env.close()
    return {k: np.stack(v) for k, v in rows.items()}


class _Regressor(nn.Module):
    """`encoder(*batch[in_keys])` -> 2-layer head -> the standardised labels."""

    def __init__(self, encoder: nn.Module, in_keys: Sequence[str], in_features: int, hidden: int = 256):
        super().__init__()
        self.encoder, self.in_keys = encoder, list(in_keys)
        self.head = nn.Sequential(nn.Linear(in_features, hidden), nn.SiLU(), nn.Linear(hidden, len(LABELS)))

    def forward(self, batch: TensorDict) -> torch.Tensor:
        return self.head(self.encoder(*(batch[k] for k in self.in_keys)))


def _observation_spec(data: Mapping[str, np.ndarray], keys: Sequence[str]):
    from torchrl.data import Composite, Unbounded

    return Composite({k: Unbounded(shape=data[k].shape[1:], dtype=torch.from_numpy(data[k][:1]).dtype)
                      for k in keys})


def _check_eval_at(eval_at: Sequence[int]) -> list[int]:
    eval_at = sorted(int(u) for u in eval_at)
    if not eval_at or eval_at[0] < 1:
        raise ValueError(f"eval_at must hold update counts >= 1, got {eval_at}")
    return eval_at


def fit(model: nn.Module, tensors: TensorDict, episode: np.ndarray, name: str, *, eval_at: Sequence[int],
        augment: nn.Module | None = None, batch_size: int = 128, lr: float = 3e-4, test_fraction: float = 0.2,
        seed: int = 0) -> list[dict[str, Any]]:
    """Adam on the MSE of the standardised labels over the train episodes; held-out RMSE per label (in label
    units) after each `eval_at` update count. The split is by episode (`test_fraction` of them held out)."""
    eval_at = _check_eval_at(eval_at)
    episodes = np.unique(episode)
    held_out = np.random.default_rng(seed).permutation(episodes)[:max(1, round(test_fraction * len(episodes)))]
    test = torch.from_numpy(np.isin(episode, held_out))
    train_td, test_td = tensors[~test], tensors[test]
    mean, std = train_td["label"].mean(0), train_td["label"].std(0).clamp_min(1e-6)
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=lr)
    generator = torch.Generator().manual_seed(seed)
    rows, t0 = [], time.perf_counter()
    for update in range(1, eval_at[-1] + 1):
        batch = train_td[torch.randint(len(train_td), (batch_size,), generator=generator)]
        if augment is not None:
            batch = augment(batch)
        loss = ((model(batch) - (batch["label"] - mean) / std) ** 2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if update in eval_at:
            with torch.no_grad():
                pred = torch.cat([model(chunk) for chunk in test_td.split(256)]) * std + mean
            rmse = ((pred - test_td["label"]) ** 2).mean(0).sqrt()
            rows.append({"variant": name, "updates": update, "train_loss": loss.item(),
                         **{f"rmse_{k}": float(v) for k, v in zip(LABELS, rmse)},
                         "seconds": round(time.perf_counter() - t0, 1)})
    return rows


def train_probe(data: Mapping[str, np.ndarray], variant: ProbeVariant, *, eval_at: Sequence[int],
                image_channels: Sequence[int] = (16, 32, 32, 32), seed: int = 0, **fit_kwargs) -> list[dict]:
    """`variant`'s regressor (a fresh encoder of its inputs, trained end to end) through `fit`."""
    from peginsert.components.augmentations import RandomShift
    from peginsert.components.encoders import make_multimodal_encoder

    torch.manual_seed(seed)
    keys = [*variant.cameras, *(("pose",) if variant.pose else ())]
    tensors = TensorDict({k: torch.from_numpy(data[k]) for k in (*keys, "label")}, batch_size=[len(data["label"])])
    encoder = make_multimodal_encoder(_observation_spec(data, keys), image_keys=variant.cameras,
                                      state_keys=("pose",) if variant.pose else (), image_channels=image_channels)
    shift = RandomShift(variant.shift_pad, list(variant.cameras)) if variant.shift_pad and variant.cameras else None
    return fit(_Regressor(encoder, keys, encoder.out_features), tensors, data["episode"], variant.name,
               eval_at=eval_at, augment=shift, seed=seed, **fit_kwargs)


def modality_encoders_of(run: str | Path, keys: Sequence[str] = CAMERA_KEYS) -> dict[str, nn.Module]:
    """The encoders (`ModalityEncoder`) of the observation `keys` in a trained run's checkpoint, any pipeline."""
    from peginsert.components.encoders import ModalityEncoder
    from peginsert.pipelines.latents import load_latent_policy
    from peginsert.pipelines.transfer import load_run_config

    cfg, checkpoint = load_run_config(run)
    policy, _ = load_latent_policy(cfg, checkpoint)
    found: dict[str, nn.Module] = {}
    for module in policy.modules():
        if isinstance(module, ModalityEncoder) and module.key in keys:
            found.setdefault(module.key, module)
    if set(found) != set(keys):
        raise ValueError(f"{run}: the policy has encoders for {sorted(found)}, the probe needs {list(keys)}")
    return found


def camera_encoders_of(run: str | Path) -> dict[str, nn.Module]:
    """The camera encoders (one per camera) of a trained run's checkpoint, any pipeline."""
    return modality_encoders_of(run, CAMERA_KEYS)


def _encode_in_chunks(encoder: nn.Module, inputs: np.ndarray, chunk: int = 256) -> list:
    """`encoder` on `inputs` in chunks of about `chunk` samples (thousands of frames at once would not fit)."""
    return [encoder(torch.from_numpy(part)) for part in np.array_split(inputs, max(1, len(inputs) // chunk))]


def posterior_snr(data: Mapping[str, np.ndarray], encoders: Mapping[str, nn.Module]) -> list[dict[str, float]]:
    """Per modality of an MVDeepMDP run (encoders with a Gaussian head, e.g. `modality_encoders_of(run,
    [*CAMERA_KEYS, "pose"])`): how far the posterior mean moves over the frames against the noise a sample adds.

    signal = mean over latent dims of std_frames(mu); noise = mean over frames and dims of sigma; snr = signal /
    noise. SAC reads a sample of the fused latent (Algorithm 7 line 4), so a modality whose mean moves far less
    than its sigma reaches the critic mostly as noise, however the fusion weighs it."""
    rows = []
    with torch.no_grad():
        for key, encoder in encoders.items():
            if getattr(encoder, "head", None) is None:
                raise ValueError(f"{key!r}: the encoder has no Gaussian head (not an MVDeepMDP run)")
            encoder = encoder.eval()
            outs = _encode_in_chunks(encoder, data[key])
            mu, sigma = torch.cat([o[0] for o in outs]), torch.cat([o[1] for o in outs])
            signal, noise = float(mu.std(0).mean()), float(sigma.mean())
            rows.append({"modality": key, "mean_spread": signal, "posterior_std": noise, "snr": signal / noise})
    return rows


def frozen_features(data: Mapping[str, np.ndarray], encoders: Mapping[str, nn.Module]) -> torch.Tensor:
    """Both cameras' embeddings (each encoder's trunk output, before any Gaussian head), concatenated [N, F]."""
    parts = []
    with torch.no_grad():
        for cam in CAMERA_KEYS:
            encoder = encoders[cam].eval()
            out = _encode_in_chunks(encoder, data[cam])
            parts.append(torch.cat([o[-1] if isinstance(o, tuple) else o for o in out]))
    return torch.cat(parts, dim=-1)


def train_frozen_probe(data: Mapping[str, np.ndarray], encoders: Mapping[str, nn.Module], name: str, *,
                       eval_at: Sequence[int], seed: int = 0, **fit_kwargs) -> list[dict]:
    """The head alone on frozen camera embeddings: what a given encoder already holds of the offset. Rows also
    give the embedding's spread over the frames (mean per-dimension std, fraction of dims under `DEAD_STD`)."""
    torch.manual_seed(seed)
    features = frozen_features(data, encoders)
    spread = features.std(0)
    stats = {"embedding_std": float(spread.mean()), "embedding_dead_fraction": float((spread < DEAD_STD).float().mean())}
    # per camera too: a policy may live on one camera while the other's embedding is flat
    widths = [encoders[cam].out_features for cam in CAMERA_KEYS]
    stats.update({f"embedding_std_{cam}": float(part.mean()) for cam, part in zip(CAMERA_KEYS, spread.split(widths))})
    # standardised per dimension over all frames (no label is used): the probe asks what the embedding holds,
    # not at which scale; a collapsed embedding (tiny spread) would otherwise look empty to Adam at this lr
    features = (features - features.mean(0)) / features.std(0).clamp_min(1e-8)
    tensors = TensorDict({"features": features, "label": torch.from_numpy(data["label"])},
                         batch_size=[len(features)])
    rows = fit(_Regressor(nn.Identity(), ["features"], features.shape[-1]), tensors, data["episode"], name,
               eval_at=eval_at, seed=seed, **fit_kwargs)
    return [{**row, **stats} for row in rows]


def reinitialized(encoders: Mapping[str, nn.Module], seed: int = 0) -> dict[str, nn.Module]:
    """Copies of `encoders` with every layer freshly initialised: the same architecture, untrained."""
    torch.manual_seed(seed)
    fresh = {k: copy.deepcopy(e) for k, e in encoders.items()}
    for encoder in fresh.values():
        for module in encoder.modules():
            if module is not encoder and hasattr(module, "reset_parameters"):
                module.reset_parameters()
    return fresh


def embedding_spread(data: Mapping[str, np.ndarray], temperatures: Sequence[float], *,
                     image_channels: Sequence[int] = (16, 32, 32, 32), seed: int = 0) -> list[dict[str, float]]:
    """At initialisation, per spatial-softmax temperature: how much the camera pathway varies over the frames
    (mean per-dimension std of camera_0's keypoints and of both cameras' embeddings) against the pose
    embedding's, the other input of the heads. The same weights at every temperature (same seed)."""
    from peginsert.components.encoders import make_multimodal_encoder

    rows = []
    keys = [*CAMERA_KEYS, "pose"]
    for temperature in temperatures:
        torch.manual_seed(seed)
        encoder = make_multimodal_encoder(_observation_spec(data, keys), image_keys=CAMERA_KEYS, state_keys=("pose",),
                                          image_channels=image_channels, keypoint_temperature=float(temperature))
        camera = encoder.encoders["camera_0"]
        with torch.no_grad():
            keypoints = camera.trunk[0](camera.pixel_scale(camera_0=torch.from_numpy(data["camera_0"])))
            pose = encoder.encoders["pose"](torch.from_numpy(data["pose"]))
        cameras = frozen_features(data, {k: encoder.encoders[k] for k in CAMERA_KEYS})
        rows.append({"temperature": float(temperature), "keypoint_std": float(keypoints.std(0).mean()),
                     "camera_embedding_std": float(cameras.std(0).mean()),
                     "pose_embedding_std": float(pose.std(0).mean())})
    return rows


def chance_rmse(data: Mapping[str, np.ndarray]) -> dict[str, float]:
    """RMSE of predicting the mean label: the floor that carries no information about the sample."""
    return {f"rmse_{k}": float(v) for k, v in zip(LABELS, data["label"].std(0))}


def xy_rmse(row: Mapping[str, Any]) -> float:
    """The per-axis RMSE of x and y together, sqrt((rmse_x² + rmse_y²) / 2), from a probe row (CSV strings too)."""
    return float(np.hypot(float(row["rmse_x_mm"]), float(row["rmse_y_mm"])) / np.sqrt(2))


def pose_floor(env_kwargs: Mapping[str, Any]) -> dict[str, float]:
    """The hidden error's std, e / sqrt(3) for U(-e, e): what a regressor that sees only the pose is left with
    (the error is drawn independently of the pose; its yaw also rotates the xy offset, a < 0.3 mm effect)."""
    e_mm, e_deg = float(env_kwargs.get("target_error_mm", 0.0)), float(env_kwargs.get("target_error_deg", 0.0))
    return {"rmse_x_mm": e_mm / np.sqrt(3), "rmse_y_mm": e_mm / np.sqrt(3), "rmse_yaw_deg": e_deg / np.sqrt(3)}


def plot(rows: Sequence[Mapping[str, Any]], references: Mapping[str, Mapping[str, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, (label, unit) in zip(axes, (("xy", "mm"), ("yaw_deg", "deg"))):
        for name in dict.fromkeys(r["variant"] for r in rows):
            mine = [r for r in rows if r["variant"] == name]
            y = [xy_rmse(r) if label == "xy" else r["rmse_yaw_deg"] for r in mine]
            ax.plot([r["updates"] for r in mine], y, marker="o", label=name)
        for (name, ref), style in zip(references.items(), ("--", ":")):
            level = xy_rmse(ref) if label == "xy" else ref["rmse_yaw_deg"]
            ax.axhline(level, color="grey", ls=style, label=name)
        ax.set(xscale="log", xlabel="supervised updates (batch 128)", ylabel=f"held-out RMSE ({unit})",
               title=f"real offset {'x, y (per axis)' if label == 'xy' else 'yaw'}")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _write_rows(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Rows to CSV, the columns in first-seen order over all rows (a missing field left empty)."""
    with Path(path).open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in rows for k in r)), restval="")
        writer.writeheader()
        writer.writerows(rows)


def load_or_collect(path: Path | None, env_kwargs: Mapping[str, Any], episodes: int, steps: int, *, seed: int = 0,
                    progress: bool = False) -> dict[str, np.ndarray]:
    """`collect`, cached in the .npz `path` (None: no cache). A cache made with other settings is made again."""
    meta = json.dumps({"env": dict(env_kwargs), "episodes": int(episodes), "steps": int(steps), "seed": int(seed)},
                      sort_keys=True)
    if path is not None and Path(path).exists():
        with np.load(path) as cached:
            if str(cached["meta"]) == meta:
                return {k: cached[k] for k in cached.files if k != "meta"}
        print(f"# {path} holds frames of other settings: collecting again", flush=True)
    data = collect(env_kwargs, episodes, steps, seed=seed, progress=progress)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, meta=np.array(meta), **data)
    return data


#: the settings a kept probe.csv row was made with (summary.json); a resumed call must match all of them
RESUME_SETTINGS = ("samples", "episodes", "steps_per_episode", "seed", "image_channels", "env")


def _parse(value: str) -> Any:
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    return value


def kept_rows(out_dir: Path, settings: Mapping[str, Any], eval_at: Sequence[int]) -> tuple[list[dict], dict]:
    """(rows, summary) of an earlier call into `out_dir` whose settings equal `settings` and whose every variant
    was measured at `eval_at`; ([], {}) without one. Another setting is an error: the rows would not compare."""
    csv_path, summary_path = out_dir / "probe.csv", out_dir / "summary.json"
    if not (csv_path.exists() and summary_path.exists()):
        return [], {}
    rows, saved = _read_resumable(csv_path, summary_path, settings)
    measured = {}
    for row in rows:
        measured.setdefault(row["variant"], []).append(row["updates"])
    if any(updates != sorted(eval_at) for updates in measured.values()):
        raise ValueError(f"cannot resume {csv_path}: its ['eval_at'] differ from this call's "
                         f"(eval_at={sorted(eval_at)!r}); delete it or call without resume")
    return rows, saved


def kept_snr_rows(out_dir: Path, settings: Mapping[str, Any], runs: Sequence[str]) -> tuple[list[dict], dict]:
    """(posterior_snr.csv rows, their {run: source}) of an earlier call with the same `settings`, less the untrained
    reference and `runs` (measured again); ([], {}) without one."""
    csv_path, summary_path = out_dir / "posterior_snr.csv", out_dir / "summary.json"
    if not (csv_path.exists() and summary_path.exists()):
        return [], {}
    rows, saved = _read_resumable(csv_path, summary_path, settings)
    rows = [row for row in rows if row["run"] not in {"untrained", *runs}]
    return rows, {k: v for k, v in saved.get("snr", {}).items() if k in {row["run"] for row in rows}}


def _read_resumable(csv_path: Path, summary_path: Path, settings: Mapping[str, Any]) -> tuple[list[dict], dict]:
    saved = json.loads(summary_path.read_text())
    settings = json.loads(json.dumps(dict(settings)))  # tuples as lists, as summary.json holds them
    differ = [k for k in RESUME_SETTINGS if saved.get(k) != settings[k]]
    if differ:
        raise ValueError(f"cannot resume {csv_path}: its {differ} differ from this call's "
                         f"({', '.join(f'{k}={settings[k]!r}' for k in differ)}); delete it or call without resume")
    with csv_path.open(newline="") as f:
        return [{k: _parse(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)], saved


def run(out_dir: Path, env_kwargs: Mapping[str, Any], *, episodes: int, steps: int, eval_at: Sequence[int],
        variants: Sequence[ProbeVariant] = VARIANTS, frozen: Mapping[str, str | Path] | None = None,
        image_channels: Sequence[int] = (16, 32, 32, 32), frames: Path | None = None,
        spread_temperatures: Sequence[float] = (), snr: Mapping[str, str | Path] | None = None, seed: int = 0,
        progress: bool = True, resume: bool = False) -> dict[str, Any]:
    """Collect (or load `frames`), train every variant, and with `frozen` ({name: run dir}) a head on each run's
    frozen camera encoders plus one on a freshly initialised copy of the first; write probe.csv / summary.json /
    curve.png, with `spread_temperatures` spread.csv (`embedding_spread`) and with `snr` ({name: MVDeepMDP run
    dir}) posterior_snr.csv (`posterior_snr` of the cameras and the pose, and of an untrained copy of the first).
    With `resume`, the rows of an earlier call with the same settings (`kept_rows`) stay, and variants they
    already hold are not probed again: runs whose checkpoints are gone keep their rows while new runs are added."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = load_or_collect(frames, env_kwargs, episodes, steps, seed=seed, progress=progress)
    collect_s = time.perf_counter() - t0
    settings = {"samples": int(len(data["label"])), "episodes": int(episodes), "steps_per_episode": int(steps),
                "seed": int(seed), "image_channels": list(image_channels), "env": dict(env_kwargs)}
    kept, saved = kept_rows(out_dir, settings, eval_at) if resume else ([], {})
    done = {row["variant"] for row in kept}
    jobs = [(v.name, lambda v=v: train_probe(data, v, eval_at=eval_at, image_channels=image_channels, seed=seed))
            for v in variants]
    if frozen:
        # encoders load when their job runs, so a kept run's checkpoint is not read; the untrained reference is
        # the first run's architecture, freshly initialised
        first = next(iter(frozen.values()))
        encoders = {"frozen: untrained": lambda: reinitialized(camera_encoders_of(first), seed),
                    **{f"frozen: {name}": lambda run=run: camera_encoders_of(run) for name, run in frozen.items()}}
        jobs += [(name, lambda name=name, load=load: train_frozen_probe(data, load(), name, eval_at=eval_at,
                                                                        seed=seed))
                 for name, load in encoders.items()]
    if not jobs and not snr:
        raise ValueError("nothing to probe: give at least one variant, frozen run or snr run")
    for name in sorted(done & {name for name, _ in jobs}):
        print(f"# {name}: already in {out_dir / 'probe.csv'}: kept", flush=True)
    jobs = [(name, job) for name, job in jobs if name not in done]
    if snr:
        keys = [*CAMERA_KEYS, "pose"]
        trained = {name: modality_encoders_of(run, keys) for name, run in snr.items()}
        kept_snr, saved["snr"] = kept_snr_rows(out_dir, settings, list(snr)) if resume else ([], {})
        snr_rows = [{"run": name, **row}
                    for name, encoders in {"untrained": reinitialized(next(iter(trained.values())), seed), **trained}.items()
                    for row in posterior_snr(data, encoders)]
        _write_rows(out_dir / "posterior_snr.csv", snr_rows[:len(keys)] + kept_snr + snr_rows[len(keys):])
        for row in snr_rows:
            print(f"# posterior SNR {row['run']} {row['modality']}: mean spread {row['mean_spread']:.4f}, "
                  f"std {row['posterior_std']:.3f}, snr {row['snr']:.3f}", flush=True)
    if spread_temperatures:
        spread = embedding_spread(data, spread_temperatures, image_channels=image_channels, seed=seed)
        _write_rows(out_dir / "spread.csv", spread)
        for row in spread:
            print(f"# spread at T={row['temperature']:g}: keypoints {row['keypoint_std']:.4f}, camera embedding "
                  f"{row['camera_embedding_std']:.4f}, pose embedding {row['pose_embedding_std']:.4f}", flush=True)
    rows: list[dict] = list(kept)
    for name, job in jobs:
        rows += job()
        last = rows[-1]
        print(f"# {name}: after {last['updates']} updates RMSE x {last['rmse_x_mm']:.2f} mm, "
              f"y {last['rmse_y_mm']:.2f} mm, yaw {last['rmse_yaw_deg']:.2f} deg ({last['seconds']} s)", flush=True)
    chance, floor = chance_rmse(data), pose_floor(env_kwargs)
    if rows:
        _write_rows(out_dir / "probe.csv", rows)
        plot(rows, {"chance (predict the mean)": chance, "pose floor (hidden error std)": floor}, out_dir / "curve.png")
    summary = {**settings, "eval_at": sorted(eval_at),
               "variants": [*(v for v in saved.get("variants", []) if v["name"] not in {x.name for x in variants}),
                            *(asdict(v) for v in variants)],
               "frozen": {**saved.get("frozen", {}), **{k: str(v) for k, v in (frozen or {}).items()}},
               "snr": {**saved.get("snr", {}), **{k: str(v) for k, v in (snr or {}).items()}},
               "chance": chance, "pose_floor": floor,
               "final": {r["variant"]: {k: r[k] for k in r if k.startswith("rmse_")}
                         for r in rows if r["updates"] == max(eval_at)},
               "collect_s": round(collect_s, 1), "total_s": round(time.perf_counter() - t0, 1)}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
