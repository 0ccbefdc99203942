"""The hostile-input run against the bridge server (issue 11), loopback only, bounded in count and time.

    python scripts/hostile_input.py --json                      # >= 10,000 requests -> results/bridge/hostile_input.json
    python scripts/hostile_input.py --per-kind 30 --warmup 20    # a quick look

Serves a sim cell (part1, no cameras) with a token from this process on a free loopback port, fires
`--per-kind` requests of every kind in `peginsert.pipelines.bridge_hostile.KINDS` in random order with
valid motions in between, and checks each answer, that refused requests moved nothing (physics state,
bit for bit), that every executed motion stayed inside the limits, that the server still answers, and
that the resident memory grew by less than --memory-bound-mib. Exits 1 when any check fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--per-kind", type=int, default=920, help="requests per kind (11 kinds)")
    parser.add_argument("--warmup", type=int, default=200, help="valid steps before the memory baseline")
    parser.add_argument("--time-limit-s", type=float, default=1500.0)
    parser.add_argument("--memory-bound-mib", type=float, default=64.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="write the report to --out")
    parser.add_argument("--out", type=Path, default=Path("results/bridge/hostile_input.json"))
    args = parser.parse_args()

    from peginsert.envs.bridge_server import BridgeServer
    from peginsert.envs.bridge_sim import SimCell
    from peginsert.envs.factory import make_settings
    from peginsert.pipelines.bridge_hostile import TOKEN, HostileRun

    cell = SimCell(make_settings(part="part1", pixels=False), seed=args.seed)
    server = BridgeServer(cell, host="127.0.0.1", port=0, token=TOKEN)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        report = HostileRun(cell, server, seed=args.seed).run(args.per_kind, time_limit_s=args.time_limit_s,
                                                              warmup=args.warmup)
    finally:
        server.shutdown()
        server.server_close()
    report["memory_bound_mib"] = args.memory_bound_mib
    report["command"] = " ".join(["python", "scripts/hostile_input.py", *sys.argv[1:]])
    failed = {"unexpected answers": sum(report["unexpected_answers_per_kind"].values()),
              "refused requests that moved the cell": report["moved_on_refused_request"],
              "out-of-bounds motions": report["out_of_bounds_motions"],
              "server not answering": int(not report["server_alive_after"]),
              "memory over the bound": int(report["rss_growth_mib"] >= args.memory_bound_mib)}
    report["passed"] = not any(failed.values())
    report["failed_checks"] = {k: v for k, v in failed.items() if v}
    text = json.dumps(report, indent=1, sort_keys=True)
    if args.json:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(f"{report['requests']} requests in {report['seconds']:.0f} s: {report['requests_per_kind']}")
    print(f"unexpected answers {report['unexpected_answers_per_kind'] or 0}, moved on refusal "
          f"{report['moved_on_refused_request']}, out-of-bounds motions {report['out_of_bounds_motions']}, "
          f"RSS growth {report['rss_growth_mib']:.1f} MiB (bound {args.memory_bound_mib} MiB): "
          f"{'PASSED' if report['passed'] else 'FAILED ' + str(report['failed_checks'])}")
    sys.exit(0 if report["passed"] else 1)


if __name__ == "__main__":
    main()
