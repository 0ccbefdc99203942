"""Sweeps through hydra-submitit-launcher: the SLURM launcher config composes to the plugin's SlurmLauncher
with our defaults, and a 2-job sweep of scripts/evaluate.py (1 trial each) runs through submitit's local
executor (`hydra/launcher=submitit_local`: the same submission path as SLURM, jobs as local processes)."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = str(ROOT / "configs")

pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="needs hydra-submitit-launcher (the dev extra)")


@pytest.mark.parametrize("config_name", ["train", "evaluate"])
def test_slurm_launcher_config_composes(config_name):
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        cfg = compose(config_name=config_name, overrides=["hydra/launcher=slurm", "hydra.launcher.partition=cpu"],
                      return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    assert (launcher.partition, launcher.cpus_per_task, launcher.mem_gb, launcher.timeout_min) == ("cpu", 2, 16, 240)
    assert launcher.submitit_folder == f"{cfg.hydra.sweep.dir}/.submitit/%j"


def test_two_job_sweep_through_submitit_local_executor(tmp_path):
    sweep = tmp_path / "sweep"
    cmd = [sys.executable, "scripts/evaluate.py", "-m", "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5",
           "policy=straight_down,pose_servo", "eval.trials=1", "eval.test_cases=[1]", "eval.record_video=false",
           "eval.progress=false", f"hydra.sweep.dir={sweep}"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "MUJOCO_GL": "egl"})
    assert out.returncode == 0, (out.stdout + out.stderr)[-3000:]
    jobs = {}
    for name in ("0_straight_down", "1_pose_servo"):
        with open(sweep / name / "eval.csv") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == 1, rows
        jobs[name] = rows[0]
    assert jobs["0_straight_down"]["method"] == "straight_down" and jobs["1_pose_servo"]["method"] == "pose_servo"
    # submitted, not run in the launcher's process: one submitit folder per job, with its result and log
    submitted = [d for d in (sweep / ".submitit").iterdir() if d.name.isdigit()]  # "%j": submitit's own
    assert len(submitted) == 2, submitted
    for job in submitted:
        assert list(job.glob("*_result.pkl")) and list(job.glob("*_log.out")), sorted(p.name for p in job.iterdir())
