"""Serve the simulated insertion cell through the robot bridge's four XML-RPC calls (thesis §3.2.1).

    python scripts/serve_cell.py --port 8765 part=part1 board=pcb1 pixels=false
    PEGINSERT_BRIDGE_TOKEN=$(cat secret) python scripts/serve_cell.py --port 8765      # with a shared secret
    python scripts/evaluate.py +env.backend=bridge +env.address=http://127.0.0.1:8765 policy=pose_servo

Binds 127.0.0.1 unless --host says otherwise; any other address needs a token (--token-file or
$PEGINSERT_BRIDGE_TOKEN; --token works but shows the secret in the process list). The cell options are
`make_env`'s (key=value, values parsed as YAML): part, board, pixels, image_size, grasp noise, the
uncertainty keys, cameras, physics, and the MDP keys that set the safety limits (workspace_radius_mm,
rotation_limit_deg, action_limits). --port 0 takes a free port; the first stdout line names the address.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from pathlib import Path

import yaml


def parse_options(pairs: list[str]) -> dict:
    options = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.isidentifier():
            raise SystemExit(f"cell options are key=value (e.g. part=part1 pixels=false), got {pair!r}")
        options[key] = yaml.safe_load(value)
    return options


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=int, default=8765, help="TCP port (0: any free one)")
    parser.add_argument("--token", default=None, help="shared secret (prefer --token-file or $PEGINSERT_BRIDGE_TOKEN)")
    parser.add_argument("--token-file", type=Path, default=None, help="file holding the shared secret")
    parser.add_argument("--seed", type=int, default=0, help="the cell's own random stream (clients of a "
                        "simulated cell normally share theirs)")
    parser.add_argument("--max-body-bytes", type=int, default=None, help="request size limit (default 64 KiB)")
    parser.add_argument("--verbose", action="store_true", help="log every request")
    parser.add_argument("options", nargs="*", help="cell options key=value (make_env's)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING, format="%(asctime)s %(message)s")

    from peginsert.envs.bridge_protocol import TOKEN_ENV_VAR
    from peginsert.envs.bridge_server import BridgeServer, ServerLimits, is_loopback
    from peginsert.envs.bridge_sim import SimCell
    from peginsert.envs.factory import make_settings, use_headless_rendering

    token = args.token
    if args.token_file is not None:
        token = args.token_file.read_text().strip()
    token = token or os.environ.get(TOKEN_ENV_VAR) or None
    if not is_loopback(args.host):
        print(f"WARNING: binding {args.host} serves the cell to other machines over plain HTTP; anyone who can "
              f"reach the port and knows the token can move it. Prefer 127.0.0.1 and an SSH tunnel.",
              file=sys.stderr, flush=True)
    use_headless_rendering()
    settings = make_settings(**parse_options(args.options))
    cell = SimCell(settings, seed=args.seed)
    limits = ServerLimits() if args.max_body_bytes is None else ServerLimits(max_body_bytes=args.max_body_bytes)
    server = BridgeServer(cell, host=args.host, port=args.port, token=token, limits=limits)
    # SIGTERM: stop serving (shutdown() must come from another thread than serve_forever's).
    signal.signal(signal.SIGTERM, lambda *_: threading.Thread(target=server.shutdown, daemon=True).start())
    print(f"serving the simulated cell {settings.part.name}/{settings.board.name} on {server.address}"
          f"{' (token required)' if token else ''}", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


if __name__ == "__main__":
    main()
