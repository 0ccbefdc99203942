"""scripts/run_experiment.py: which runs a sweep starts, skips and collects."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def run_experiment(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("_run_experiment", ROOT / "scripts" / "run_experiment.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, "ROOT", tmp_path)
    monkeypatch.setattr(module, "POLL_S", 0.05)
    # A stand-in for scripts/train.py: writes what a finished training run leaves in hydra.run.dir.
    fake_train = tmp_path / "scripts" / "train.py"
    fake_train.parent.mkdir()
    fake_train.write_text(
        "import json, sys\nfrom pathlib import Path\n"
        "args = dict(a.split('=', 1) for a in sys.argv[1:])\n"
        "run = Path(args['hydra.run.dir']); run.mkdir(parents=True, exist_ok=True)\n"
        "(run / 'eval.csv').write_text('test_case,success_rate\\n1,0.5\\n')\n"
        "(run / 'summary.json').write_text(json.dumps({'seed': int(args['seed'])}))\n")
    # A stand-in for scripts/transfer_eval.py: one eval.csv per scenario under <run>/transfer/.
    (tmp_path / "scripts" / "transfer_eval.py").write_text(
        "import os, sys\nfrom pathlib import Path\n"
        "assert not os.environ.get('FAKE_TRANSFER_FAILS'), 'transfer evaluation failed'\n"
        "run = Path(sys.argv[1]); i = sys.argv.index('--scenarios'); j = sys.argv.index('--trials')\n"
        "assert (run / 'summary.json').exists(), 'evaluated before training finished'\n"
        "for s in sys.argv[i + 1:j]:\n"
        "    (run / 'transfer' / s).mkdir(parents=True, exist_ok=True)\n"
        "    (run / 'transfer' / s / 'eval.csv').write_text(f'scenario,trials\\n{s},{sys.argv[j + 1]}\\n')\n"
        "(run / 'transfer' / 'transfer.md').write_text('tables')\n")
    # A stand-in for scripts/adapt.py: needs the transferability table, writes adaptation/summary.json.
    (tmp_path / "scripts" / "adapt.py").write_text(
        "import os, sys\nfrom pathlib import Path\n"
        "assert not os.environ.get('FAKE_ADAPT_FAILS'), 'adaptation failed'\n"
        "run = Path(sys.argv[1]); below = sys.argv[sys.argv.index('--below') + 1]\n"
        "assert (run / 'transfer' / 'transferability' / 'eval.csv').exists(), 'adapted before the zero-shot table'\n"
        "(run / 'adaptation' / 'part2').mkdir(parents=True, exist_ok=True)\n"
        "(run / 'adaptation' / 'part2' / 'episodes.csv').write_text('episode,env_steps,success\\n1,10,1.0\\n')\n"
        "(run / 'adaptation' / 'summary.json').write_text(f'{{\"below\": {below}}}')\n")
    # A stand-in for scripts/dump_latents.py: writes what the real one leaves in --out.
    (tmp_path / "scripts" / "dump_latents.py").write_text(
        "import sys\nfrom pathlib import Path\n"
        "run = Path(sys.argv[1]); out = Path(sys.argv[sys.argv.index('--out') + 1]); out.mkdir(parents=True)\n"
        "assert (run / 'summary.json').exists(), 'latents before training finished'\n"
        "(out / 'latents_gpoe.npz').write_bytes(b'npz')\n"
        "(out / 'separation.csv').write_text(f'label,episodes\\ngpoe,{sys.argv[sys.argv.index(\"--episodes\") + 1]}\\n')\n")
    return module


def _commit(results: Path, label: str, rate: str) -> None:
    (results / label).mkdir(parents=True)
    (results / label / "eval.csv").write_text(f"test_case,success_rate\n1,{rate}\n")
    (results / label / "summary.json").write_text("{}")


def _trained_outputs(tmp_path: Path, transferability: bool = False) -> Path:
    """outputs/ of a seed0 run trained (and with `transferability`, evaluated on it) by an earlier invocation."""
    run_dir = tmp_path / "outputs" / "experiments" / "exp" / "seed0"
    run_dir.mkdir(parents=True)
    if transferability:
        (run_dir / "transfer" / "transferability").mkdir(parents=True)
        (run_dir / "transfer" / "transferability" / "eval.csv").write_text("scenario,trials\ntransferability,3\n")
    (run_dir / "eval.csv").write_text("test_case,success_rate\n1,0.75\n")
    (run_dir / "summary.json").write_text("{}")
    return run_dir


def test_committed_runs_are_skipped_on_a_fresh_machine(run_experiment, tmp_path, monkeypatch, capsys):
    results = tmp_path / "results" / "exp"
    _commit(results, "seed0", "1.0")  # committed by an earlier session; outputs/ is gone
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "1", "--", "pipeline=x"])
    run_experiment.main()
    out = capsys.readouterr().out
    assert "seed0 already in" in out and "start seed0" not in out
    assert "start seed1" in out
    assert not (tmp_path / "outputs" / "experiments" / "exp" / "seed0").exists()
    assert json.loads((results / "seed1" / "summary.json").read_text()) == {"seed": 1}
    merged = (results / "eval.csv").read_text().splitlines()
    assert merged == ["run,test_case,success_rate", "seed0,1,1.0", "seed1,1,0.5"]


def test_a_call_on_other_runs_adds_to_the_merged_rows(run_experiment, tmp_path, monkeypatch, capsys):
    # e.g. the baselines in two calls with different trial counts: the second call keeps the first's rows
    results = tmp_path / "results" / "exp"
    _commit(results, "seed0", "1.0")
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0"])
    run_experiment.main()
    (results / "stale_folder_without_rows").mkdir()
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "2"])
    run_experiment.main()
    assert "(2 runs: seed0 seed2)" in capsys.readouterr().out
    merged = (results / "eval.csv").read_text().splitlines()
    assert merged == ["run,test_case,success_rate", "seed0,1,1.0", "seed2,1,0.5"]
    # the earlier file's order is kept when a later call names a run that sorts first
    _commit(results, "a_method", "0.0")
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "1"])
    run_experiment.main()
    runs = [line.split(",")[0] for line in (results / "eval.csv").read_text().splitlines()[1:]]
    assert runs == ["seed0", "seed2", "seed1", "a_method"]


def test_finished_outputs_are_collected_not_rerun(run_experiment, tmp_path, monkeypatch, capsys):
    run_dir = tmp_path / "outputs" / "experiments" / "exp" / "seed0"
    run_dir.mkdir(parents=True)
    (run_dir / "eval.csv").write_text("test_case,success_rate\n1,0.25\n")
    (run_dir / "summary.json").write_text("{}")
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0"])
    run_experiment.main()
    out = capsys.readouterr().out
    assert "seed0 already complete" in out and "start seed0" not in out
    assert (tmp_path / "results" / "exp" / "seed0" / "eval.csv").read_text().endswith("1,0.25\n")


def test_scenarios_run_after_training_and_are_collected(run_experiment, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "robustness",
                                      "cross_domain", "--scenario-trials", "7"])
    run_experiment.main()
    out = capsys.readouterr().out
    assert out.index("train.py") < out.index("transfer_eval.py")
    seed0 = tmp_path / "results" / "exp" / "seed0"
    assert (seed0 / "transfer" / "robustness" / "eval.csv").read_text() == "scenario,trials\nrobustness,7\n"
    assert (seed0 / "transfer" / "cross_domain" / "eval.csv").exists()
    assert (seed0 / "transfer" / "transfer.md").read_text() == "tables"


def test_a_run_committed_without_its_scenarios_is_not_skipped(run_experiment, tmp_path, monkeypatch, capsys):
    results = tmp_path / "results" / "exp"
    _commit(results, "seed0", "1.0")
    run_dir = tmp_path / "outputs" / "experiments" / "exp" / "seed0"  # trained, scenarios not evaluated
    run_dir.mkdir(parents=True)
    (run_dir / "eval.csv").write_text("test_case,success_rate\n1,0.75\n")
    (run_dir / "summary.json").write_text("{}")
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "robustness"])
    run_experiment.main()
    out = capsys.readouterr().out
    assert "already in" not in out and "train.py" not in out and "transfer_eval.py" in out
    assert (results / "seed0" / "transfer" / "robustness" / "eval.csv").exists()
    assert (results / "seed0" / "eval.csv").read_text().endswith("1,0.75\n")
    # now complete: a rerun skips it
    run_experiment.main()
    assert "seed0 already in" in capsys.readouterr().out


def test_a_committed_run_whose_checkpoint_is_gone_says_it_trains_again(run_experiment, tmp_path, monkeypatch, capsys):
    results = tmp_path / "results" / "exp"
    _commit(results, "seed0", "1.0")  # trained and committed, robustness done, cross_domain not; outputs/ gone
    (results / "seed0" / "transfer" / "robustness").mkdir(parents=True)
    (results / "seed0" / "transfer" / "robustness" / "eval.csv").write_text("scenario,trials\nrobustness,3\n")
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "robustness",
                                      "cross_domain"])
    run_experiment.main()
    out = capsys.readouterr().out
    assert "seed0: results/ holds its training but not cross_domain, and its checkpoint is gone" in out
    assert "train.py" in out  # retrained: the scenarios need a checkpoint, and the new run's files replace the old
    assert (results / "seed0" / "eval.csv").read_text().endswith("1,0.5\n")
    assert (results / "seed0" / "transfer" / "cross_domain" / "eval.csv").exists()


def test_only_the_missing_zero_shot_scenarios_are_evaluated(run_experiment, tmp_path, monkeypatch, capsys):
    run_dir = _trained_outputs(tmp_path, transferability=True)  # an interrupted sweep evaluated transferability
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "robustness",
                                      "transferability", "--scenario-trials", "5"])
    run_experiment.main()
    out = capsys.readouterr().out
    command = next(line for line in out.splitlines() if "transfer_eval.py" in line)
    assert "robustness" in command and "transferability" not in command
    assert (run_dir / "transfer" / "transferability" / "eval.csv").read_text().endswith("transferability,3\n")
    seed0 = tmp_path / "results" / "exp" / "seed0" / "transfer"
    assert (seed0 / "robustness" / "eval.csv").read_text().endswith("robustness,5\n")
    assert (seed0 / "transferability" / "eval.csv").exists()


def test_unknown_scenario_and_scenarios_for_baselines_are_refused(run_experiment, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "moon"])
    with pytest.raises(SystemExit):
        run_experiment.main()
    assert "unknown scenario(s) ['moon']" in capsys.readouterr().err
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--methods", "pose_servo", "--scenarios",
                                      "robustness"])
    with pytest.raises(SystemExit):
        run_experiment.main()
    assert "scripted --methods have none" in capsys.readouterr().err


def test_adaptation_runs_after_the_zero_shot_tables_and_is_collected(run_experiment, tmp_path, monkeypatch, capsys):
    argv = ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "transferability", "adaptation"]
    monkeypatch.setattr(sys, "argv", argv)
    run_experiment.main()
    out = capsys.readouterr().out
    assert out.index("train.py") < out.index("transfer_eval.py") < out.index("adapt.py")
    seed0 = tmp_path / "results" / "exp" / "seed0"
    assert json.loads((seed0 / "adaptation" / "summary.json").read_text()) == {"below": 0.9}
    assert (seed0 / "adaptation" / "part2" / "episodes.csv").read_text().startswith("episode,env_steps,success")
    run_experiment.main()  # complete now: skipped
    assert "seed0 already in" in capsys.readouterr().out


def test_a_run_missing_only_its_adaptation_runs_adapt_alone(run_experiment, tmp_path, monkeypatch, capsys):
    _trained_outputs(tmp_path, transferability=True)
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "transferability",
                                      "adaptation"])
    run_experiment.main()
    out = capsys.readouterr().out
    assert "adapt.py" in out and "train.py" not in out and "transfer_eval.py" not in out
    assert (tmp_path / "results" / "exp" / "seed0" / "adaptation" / "summary.json").exists()


def test_a_trained_run_reaches_results_before_its_scenarios_run(run_experiment, tmp_path, monkeypatch, capsys):
    _trained_outputs(tmp_path)
    monkeypatch.setenv("FAKE_TRANSFER_FAILS", "1")  # the first step after training fails
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "transferability"])
    with pytest.raises(SystemExit):
        run_experiment.main()
    assert (tmp_path / "results" / "exp" / "seed0" / "eval.csv").read_text() == "test_case,success_rate\n1,0.75\n"


def test_adaptation_without_transferability_is_refused(run_experiment, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "adaptation"])
    with pytest.raises(SystemExit):
        run_experiment.main()
    assert "add transferability to --scenarios" in capsys.readouterr().err


def test_latents_run_alone_when_only_they_are_missing_and_are_collected(run_experiment, tmp_path, monkeypatch,
                                                                        capsys):
    _trained_outputs(tmp_path, transferability=True)
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "transferability",
                                      "latents"])
    run_experiment.main()
    out = capsys.readouterr().out
    assert "dump_latents.py" in out and "train.py" not in out and "transfer_eval.py" not in out
    latents = tmp_path / "results" / "exp" / "seed0" / "latents"
    assert (latents / "separation.csv").read_text() == f"label,episodes\ngpoe,{run_experiment.LATENT_EPISODES}\n"
    assert (latents / "latents_gpoe.npz").read_bytes() == b"npz"
    run_experiment.main()  # complete now: skipped
    assert "seed0 already in" in capsys.readouterr().out


def test_adaptation_seeds_pick_the_runs_that_adapt(run_experiment, tmp_path, monkeypatch, capsys):
    argv = ["run_experiment.py", "exp", "--seeds", "0", "1", "--scenarios", "transferability", "latents", "adaptation",
            "--adaptation-seeds", "0"]
    monkeypatch.setattr(sys, "argv", argv)
    run_experiment.main()
    out = capsys.readouterr().out
    assert out.count("adapt.py") == 1 and out.count("dump_latents.py") == 2
    assert out.index("dump_latents.py") < out.index("adapt.py")  # the cheap pseudo-scenario first
    results = tmp_path / "results" / "exp"
    assert (results / "seed0" / "adaptation" / "summary.json").exists()
    assert not (results / "seed1" / "adaptation").exists() and (results / "seed1" / "latents" / "separation.csv").exists()
    run_experiment.main()  # both complete for what they take part in: skipped
    out = capsys.readouterr().out
    assert "seed0 already in" in out and "seed1 already in" in out
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "2", "--scenarios", "transferability",
                                      "adaptation", "--adaptation-seeds", "0"])
    run_experiment.main()  # seed 2 does not adapt
    assert "adapt.py" not in capsys.readouterr().out and not (results / "seed2" / "adaptation").exists()
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "transferability",
                                      "--adaptation-seeds", "0"])
    with pytest.raises(SystemExit):
        run_experiment.main()
    assert "--adaptation-seeds [0] picks the runs that take the adaptation scenario" in capsys.readouterr().err


def test_finished_steps_reach_results_before_a_later_step_fails(run_experiment, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FAKE_ADAPT_FAILS", "1")
    monkeypatch.setattr(sys, "argv", ["run_experiment.py", "exp", "--seeds", "0", "--scenarios", "transferability",
                                      "adaptation"])
    with pytest.raises(SystemExit, match="runs failed: \\['seed0'\\]"):
        run_experiment.main()
    seed0 = tmp_path / "results" / "exp" / "seed0"
    assert (seed0 / "eval.csv").read_text() == "test_case,success_rate\n1,0.5\n"
    assert (seed0 / "transfer" / "transferability" / "eval.csv").exists() and not (seed0 / "adaptation").exists()
    monkeypatch.delenv("FAKE_ADAPT_FAILS")
    capsys.readouterr()
    run_experiment.main()  # partly in results/, not committed: the missing step runs, on the kept outputs
    out = capsys.readouterr().out
    assert "adapt.py" in out and "train.py" not in out and (seed0 / "adaptation" / "summary.json").exists()


def test_a_run_stopped_before_history_json_is_collected_from_its_csv_logger(run_experiment, tmp_path):
    run_dir = tmp_path / "run"
    scalars = run_dir / "logs" / "mvdeepmdp_cpu" / "scalars"
    (scalars / "train").mkdir(parents=True)
    (scalars / "train" / "success_rate.csv").write_text("500,0.0\n1000,0.25\n")
    (scalars / "updates.csv").write_text("500,41.0\n1000,91.0\n1500,141.0\n")
    run_experiment.collect(run_dir, tmp_path / "dest")
    lines = (tmp_path / "dest" / "history.csv").read_text().splitlines()
    assert lines == ["env_steps,train/success_rate,updates", "500,0.0,41.0", "1000,0.25,91.0", "1500,,141.0"]
