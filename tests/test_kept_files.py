"""The small-file lists that results/ keeps of a run: tables and curves copied, checkpoints and buffers left."""

from peginsert.pipelines.kept_files import ADAPTATION_FILES, copy_matching


def test_adaptation_files_keep_reports_and_curves_and_leave_checkpoints(tmp_path):
    src = tmp_path / "adaptation_thesis_30ep"
    kept = ["summary.json", "adaptation.md", "adaptation.png", "part6/episodes.csv", "part6/eval.csv",
            "part6/pad/eval.csv", "part6/pad/summary.json", "part7/eval.csv"]
    left = ["part6/checkpoints/last.pt", "part6/checkpoints/last.rb-1/storage/obs.memmap", "part6/train.log",
            "part6/logs/mvdeepmdp_cpu/scalars/train/success_rate.csv", "part6/.hydra/config.yaml"]
    for i, name in enumerate(kept + left):
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        (src / name).write_text(f"file {i}\n")
    dest = tmp_path / "results" / "seed1" / src.name
    copies = copy_matching(src, dest, ADAPTATION_FILES)
    assert sorted(p.relative_to(dest).as_posix() for p in copies) == sorted(kept)
    assert sorted(p.relative_to(dest).as_posix() for p in dest.rglob("*") if p.is_file()) == sorted(kept)
    assert all((dest / n).read_text() == (src / n).read_text() for n in kept)


def test_copy_matching_from_a_missing_folder_copies_nothing(tmp_path):
    assert copy_matching(tmp_path / "never_made", tmp_path / "dest", ADAPTATION_FILES) == []
    assert not (tmp_path / "dest").exists()
