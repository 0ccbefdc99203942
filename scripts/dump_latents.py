"""Latent states of trained runs on several parts, their part separation and t-SNE (thesis Fig. 4.6).

    python scripts/dump_latents.py RUN_DIR --parts part1 part2 part3 part4 part5 part6 part7 \
        --episodes 2 --out outputs/latents
    python scripts/dump_latents.py RUN_GPOE RUN_POE RUN_MOE RUN_NAIVE --out outputs/latents   # one panel each
    python scripts/dump_latents.py results/a/seed0/latents/latents_gpoe.npz results/b/seed0/latents/latents_deepmdp_cpu.npz \
        --labels MVDeepMDP DeepMDP --out results/chapter4/fig4_6                     # from saved latents, no rollout

Each input is a run directory (or checkpoint), whose deterministic policy is rolled out on every part
(pipelines/latents.py: MVDeepMDP's z_joint, the SAC core's encoder output), or a saved `.npz` of this
script. Writes `<out>/latents_<label>.npz` for every rolled-out run, `<out>/separation.csv` (label, source,
latents, dims, parts, silhouette of the part labels) and `<out>/tsne.png` (one panel per input, coloured by
part). `<label>` is the run's fusion name for MVDeepMDP, its pipeline name else, and for a saved
`<run>/latents/latents_<label>.npz` "<label> (<run>)" (or --labels).
"""

from __future__ import annotations

import argparse
import csv
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

from peginsert.pipelines.latents import (  # noqa: E402
    DEFAULT_PARTS,
    collect_latents,
    load_latents,
    part_separation,
    plot_tsne,
    run_label,
    save_latents,
)


def _label(source: str) -> str:
    from peginsert.pipelines.transfer import load_run_config

    if source.endswith(".npz"):  # <run>/latents/latents_<label>.npz -> "<label> (<run>)", e.g. "gpoe (seed0)"
        path = Path(source)
        label = path.stem.removeprefix("latents_")
        return f"{label} ({path.parent.parent.name})" if path.parent.name == "latents" else label
    return run_label(load_run_config(source)[0])


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sources", nargs="+", help="run directories (or checkpoint files) or saved latents .npz files")
    p.add_argument("--parts", nargs="+", default=list(DEFAULT_PARTS), help="parts to roll out (runs only)")
    p.add_argument("--episodes", type=int, default=2, help="episodes per part (default 2)")
    p.add_argument("--max-steps", type=int, default=None, help="steps per episode (default: the MDP's limit)")
    p.add_argument("--test-case", type=int, default=1)
    p.add_argument("--perplexity", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--labels", nargs="+", default=None, help="one label per source (default: see above)")
    p.add_argument("--out", default="outputs/latents")
    args = p.parse_args(argv)
    if args.labels is not None and len(args.labels) != len(args.sources):
        p.error(f"--labels needs one label per source: {len(args.labels)} labels for {len(args.sources)} sources")
    missing = [s for s in args.sources if not Path(s).exists()]
    if missing:
        p.error(f"no such run directory or latents file: {missing}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    panels, rows = {}, []
    for i, source in enumerate(args.sources):
        label = args.labels[i] if args.labels else _label(source)
        while label in panels:
            label += "'"
        if source.endswith(".npz"):
            data = load_latents(source)
        else:
            data = collect_latents(source, args.parts, episodes=args.episodes, max_steps=args.max_steps,
                                   test_case=args.test_case, seed=args.seed)
            save_latents(data, out / f"latents_{label.replace('/', '_')}.npz")
        panels[label] = data
        rows.append({"label": label, "source": source, "latents": len(data["latent"]),
                     "dims": data["latent"].shape[1], "parts": len(set(data["part"])),
                     "silhouette": round(part_separation(data), 4)})
        print(f"{source}: {rows[-1]['latents']} latents ({rows[-1]['dims']}-d) on {rows[-1]['parts']} parts, "
              f"part silhouette {rows[-1]['silhouette']:.3f}")
    with (out / "separation.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    path = plot_tsne(panels, out / "tsne.png", perplexity=args.perplexity, seed=args.seed)
    print(f"wrote {path} and {out / 'separation.csv'}")
    return panels


if __name__ == "__main__":
    main()
