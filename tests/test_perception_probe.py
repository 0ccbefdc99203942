"""The supervised perception probe (pipelines/perception_probe.py, scripts/perception_probe.py)."""

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from peginsert.pipelines.perception_probe import (
    LABELS,
    ProbeVariant,
    collect,
    embedding_spread,
    load_or_collect,
    pose_floor,
    posterior_snr,
    reinitialized,
    train_probe,
)

ROOT = Path(__file__).resolve().parents[1]
NO_NOISE = dict(pose_noise_mm=0.0, pose_noise_deg=0.0, wrench_noise_n=0.0, wrench_noise_nmm=0.0)


def test_labels_are_the_tool_pose_relative_to_the_real_board():
    kw = dict(pixels=True, image_size=32, l_xy_mm=5.0, l_psi_deg=15.0, **NO_NOISE)
    exact = collect(dict(kw, target_error_mm=0.0, target_error_deg=0.0), episodes=2, steps=2)
    assert exact["camera_0"].shape[1:] == (32, 32, 3) and exact["camera_0"].dtype == np.uint8
    assert exact["label"].shape == (len(exact["pose"]), len(LABELS)) and len(exact["pose"]) >= 4
    # no placement error: the real board is the programmed target, so the label is the observed pose
    np.testing.assert_allclose(exact["label"], exact["pose"][:, [0, 1, 5]], atol=1e-4)

    hidden = collect(dict(kw, target_error_mm=2.0, target_error_deg=3.0), episodes=3, steps=2)
    yaw_error = hidden["label"][:, 2] - hidden["pose"][:, 5]  # the episode's hidden yaw error
    for episode in np.unique(hidden["episode"]):
        mine = yaw_error[hidden["episode"] == episode]
        np.testing.assert_allclose(mine, mine[0], atol=1e-3)  # one draw per episode
    assert np.all(np.abs(yaw_error) <= 3.0 + 1e-4) and np.abs(yaw_error).max() > 0.05
    assert np.abs(hidden["label"][:, :2] - hidden["pose"][:, :2]).max() > 0.05


def synthetic(n=600, episodes=60, seed=0):
    rng = np.random.default_rng(seed)
    pose = rng.normal(size=(n, 6)).astype(np.float32)
    return {"pose": pose, "label": (pose[:, [0, 1, 5]] * [1.0, 2.0, 3.0]).astype(np.float32),
            "camera_0": rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8),
            "camera_1": rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8),
            "episode": np.repeat(np.arange(episodes), n // episodes)}


def test_the_probe_learns_what_its_inputs_hold_and_nothing_else():
    data = synthetic()
    chance = data["label"].std(0)
    pose = train_probe(data, ProbeVariant("pose", cameras=(), pose=True), eval_at=[10, 400])
    assert [r["updates"] for r in pose] == [10, 400] and all(r["variant"] == "pose" for r in pose)
    final = np.array([pose[-1][f"rmse_{k}"] for k in LABELS])
    assert np.all(final < 0.25 * chance), (final, chance)  # the label is a linear function of the pose
    noise = train_probe(data, ProbeVariant("cameras", cameras=("camera_0", "camera_1"), pose=False), eval_at=[100],
                        image_channels=(8, 8, 8, 8))
    held_out = np.array([noise[-1][f"rmse_{k}"] for k in LABELS])
    assert np.all(held_out > 0.8 * chance), (held_out, chance)  # random frames: no better than the mean


def test_a_one_camera_variant_reads_that_camera_alone():
    """camera_1 shows a bright square where the label says, camera_0 noise: only the camera_1 probe learns it."""
    rng = np.random.default_rng(0)
    n = 600
    rows, cols = rng.integers(0, 12, n), rng.integers(0, 12, n)
    shown = np.zeros((n, 16, 16, 3), dtype=np.uint8)
    for i, (r, c) in enumerate(zip(rows, cols)):
        shown[i, r:r + 4, c:c + 4] = 255
    data = {"camera_0": rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8), "camera_1": shown,
            "pose": np.zeros((n, 6), np.float32), "episode": np.repeat(np.arange(60), n // 60),
            "label": np.stack([cols, rows, np.zeros(n)], 1).astype(np.float32)}
    chance = data["label"][:, :2].std(0)
    final = {cam: np.array([train_probe(data, ProbeVariant(cam, cameras=(cam,), pose=False), eval_at=[300],
                                        image_channels=(8, 8, 8, 8))[-1][f"rmse_{k}"] for k in LABELS[:2]])
             for cam in ("camera_0", "camera_1")}
    assert np.all(final["camera_1"] < 0.5 * chance), (final, chance)
    assert np.all(final["camera_0"] > 0.8 * chance), (final, chance)


def test_a_sharper_spatial_softmax_spreads_the_untrained_camera_pathway_and_leaves_the_pose_alone():
    rows = embedding_spread(synthetic(n=64, episodes=8), [1.0, 0.1], image_channels=(8, 8, 8, 8))
    assert [r["temperature"] for r in rows] == [1.0, 0.1]
    assert rows[1]["keypoint_std"] > 3 * rows[0]["keypoint_std"]
    assert rows[1]["camera_embedding_std"] > rows[0]["camera_embedding_std"]
    assert rows[0]["pose_embedding_std"] == pytest.approx(rows[1]["pose_embedding_std"])  # same seed, same weights


def test_pose_floor_is_the_hidden_errors_std():
    floor = pose_floor({"target_error_mm": 2.0, "target_error_deg": 3.0})
    draws = np.random.default_rng(0).uniform(-2.0, 2.0, 200_000)
    assert floor["rmse_x_mm"] == pytest.approx(draws.std(), rel=0.01) and floor["rmse_yaw_deg"] == pytest.approx(3 / 3**0.5)
    with pytest.raises(ValueError, match=r"eval_at must hold update counts >= 1, got \[0\]"):
        train_probe(synthetic(), ProbeVariant("pose", cameras=(), pose=True), eval_at=[0])


def test_script_writes_the_probe_files(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "scripts"))
    import perception_probe

    summary = perception_probe.main(["--episodes", "4", "--steps", "1", "--eval-at", "1", "3", "--variants", "pose",
                                     "cameras+pose+shift", "--out", str(tmp_path), "--no-progress",
                                     "--frames", str(tmp_path / "frames.npz"), "env.image_size=32"])
    rows = (tmp_path / "probe.csv").read_text().splitlines()
    assert rows[0].split(",")[:3] == ["variant", "updates", "train_loss"] and len(rows) == 1 + 2 * 2
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved == json.loads(json.dumps(summary)) and saved["env"]["target_error_mm"] == 2.0
    assert set(saved["final"]) == {"pose", "cameras+pose+shift"} and (tmp_path / "curve.png").stat().st_size > 10_000
    import peginsert.pipelines.perception_probe as probe

    calls = []
    monkeypatch.setattr(probe, "collect", lambda *a, **k: calls.append(a) or synthetic(n=20, episodes=4))
    cached = load_or_collect(tmp_path / "frames.npz", saved["env"], episodes=4, steps=1)  # same settings: the cache
    assert calls == [] and len(cached["label"]) == saved["samples"] and cached["camera_0"].shape[1:] == (32, 32, 3)
    other = load_or_collect(tmp_path / "frames.npz", saved["env"], episodes=5, steps=1)  # other settings: collected
    assert len(calls) == 1 and len(other["label"]) == 20


class _LinearGaussian(nn.Module):
    """mu = x W, sigma = a constant: a Gaussian-headed encoder whose SNR is known in closed form."""

    def __init__(self, weight, sigma, head=True):
        super().__init__()
        self.weight, self.sigma = weight, sigma
        self.head = nn.Identity() if head else None

    def forward(self, x):
        mu = x @ self.weight
        return mu, torch.full_like(mu, self.sigma), mu


def test_posterior_snr_is_the_spread_of_the_mean_over_the_posterior_std():
    rng = np.random.default_rng(0)
    data = {"pose": rng.normal(size=(300, 6)).astype(np.float32), "camera_0": rng.normal(size=(300, 6)).astype(np.float32)}
    weight = torch.linspace(-1, 1, 6 * 4).reshape(6, 4)
    rows = posterior_snr(data, {"pose": _LinearGaussian(weight, 0.5), "camera_0": _LinearGaussian(weight * 0.01, 0.5)})
    mu = torch.from_numpy(data["pose"]) @ weight
    expected = float(mu.std(0).mean())
    assert [r["modality"] for r in rows] == ["pose", "camera_0"]
    assert rows[0]["mean_spread"] == pytest.approx(expected, rel=1e-5)
    assert rows[0]["posterior_std"] == pytest.approx(0.5)
    assert rows[0]["snr"] == pytest.approx(expected / 0.5, rel=1e-5)
    camera_mu = torch.from_numpy(data["camera_0"]) @ (weight * 0.01)
    assert rows[1]["snr"] == pytest.approx(float(camera_mu.std(0).mean()) / 0.5, rel=1e-5)
    with pytest.raises(ValueError, match="no Gaussian head"):
        posterior_snr(data, {"pose": _LinearGaussian(weight, 0.5, head=False)})


def test_resume_keeps_the_earlier_rows_and_probes_only_what_is_new(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "scripts"))
    import perception_probe

    common = ["--episodes", "4", "--steps", "1", "--out", str(tmp_path), "--no-progress",
              "--frames", str(tmp_path / "frames.npz"), "env.image_size=32"]
    perception_probe.main(["--eval-at", "1", "2", "--variants", "pose", *common])
    first = (tmp_path / "probe.csv").read_text().splitlines()
    summary = perception_probe.main(["--eval-at", "1", "2", "--variants", "pose", "cameras", "--resume", *common])
    rows = (tmp_path / "probe.csv").read_text().splitlines()
    assert "# pose: already in" in capsys.readouterr().out
    assert rows[:3] == first[:3]  # the pose rows as they were, their timings included
    assert [r.split(",")[0] for r in rows[1:]] == ["pose", "pose", "cameras", "cameras"]
    assert set(summary["final"]) == {"pose", "cameras"} and summary["eval_at"] == [1, 2]
    summary = perception_probe.main(["--eval-at", "1", "2", "--variants", "cameras", "--resume", *common])
    assert [v["name"] for v in summary["variants"]] == ["pose", "cameras"]  # the kept variant stays described
    with pytest.raises(ValueError, match=r"its \['eval_at'\] differ"):
        perception_probe.main(["--eval-at", "1", "3", "--variants", "cameras+pose", "--resume", *common])
    with pytest.raises(ValueError, match=r"its \['seed'\] differ"):
        perception_probe.main(["--eval-at", "1", "2", "--variants", "pose", "--resume", "--seed", "1",
                               "--frames", "none", *common[:-3], "env.image_size=32"])


def test_resume_keeps_the_posterior_snr_rows_of_runs_not_measured_again(tmp_path, monkeypatch):
    """`make results-posterior-snr` with one new run adds its rows; the rows of runs whose checkpoints are gone stay."""
    import peginsert.pipelines.perception_probe as probe

    # a run's "encoders" is its name; posterior_snr reports the name's length as its spread (an independent value)
    monkeypatch.setattr(probe, "modality_encoders_of", lambda run, keys: str(run))
    monkeypatch.setattr(probe, "reinitialized", lambda encoders, seed: "untrained")
    monkeypatch.setattr(probe, "posterior_snr", lambda data, encoders: [
        {"modality": m, "mean_spread": float(len(encoders)), "posterior_std": 1.0, "snr": float(len(encoders))}
        for m in ("camera_0", "camera_1", "pose")])
    common = dict(episodes=4, steps=1, eval_at=[1], variants=[], frames=tmp_path / "frames.npz", progress=False,
                  env_kwargs={"pixels": True, "image_size": 32})
    probe.run(tmp_path, snr={"a": "run_a"}, **common)
    summary = probe.run(tmp_path, snr={"bb": "run_bbbb"}, resume=True, **common)
    with (tmp_path / "posterior_snr.csv").open() as f:
        rows = [(r["run"], r["modality"], float(r["mean_spread"])) for r in csv.DictReader(f)]
    assert [r[0] for r in rows] == ["untrained"] * 3 + ["a"] * 3 + ["bb"] * 3
    assert {r[2] for r in rows if r[0] == "a"} == {5.0} and {r[2] for r in rows if r[0] == "bb"} == {8.0}
    assert summary["snr"] == {"a": "run_a", "bb": "run_bbbb"}
    probe.run(tmp_path, snr={"a": "run_aa"}, resume=True, **common)  # a measured again: replaced, bb kept
    with (tmp_path / "posterior_snr.csv").open() as f:
        assert [(r["run"], r["mean_spread"]) for r in csv.DictReader(f)][3::3] == [("bb", "8.0"), ("a", "6.0")]
    with pytest.raises(ValueError, match=r"its \['seed'\] differ"):
        probe.run(tmp_path, snr={"c": "run_c"}, resume=True, seed=1, **dict(common, frames=None))


def test_the_untrained_reference_resets_every_layer_the_spatial_softmax_temperature_included():
    from peginsert.components.encoders import SpatialSoftmax

    trained = nn.Sequential(nn.Conv2d(3, 4, 3), SpatialSoftmax(temperature=0.5))
    with torch.no_grad():
        trained[1].log_temperature.fill_(1.0)  # a trained run's temperature
    fresh = reinitialized({"camera_0": trained}, seed=0)["camera_0"]
    assert fresh[1].log_temperature.exp().item() == pytest.approx(0.5)
    assert trained[1].log_temperature.item() == 1.0  # the run's own encoder is untouched
    again = reinitialized({"camera_0": trained}, seed=0)["camera_0"]
    for a, b in zip(fresh.parameters(), again.parameters()):  # the same seed: the same untrained copy
        torch.testing.assert_close(a, b, rtol=0, atol=0)
