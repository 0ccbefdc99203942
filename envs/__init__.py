"""peginsert.envs: the insertion MDP, its MuJoCo/dm_control backend, the parts and boards catalogue.

Public entry points: `make_env` (TorchRL env), the gymnasium id `peginsert/Insertion-v0`, the
catalogue (`part_names`, `board_names`, `get_part`, `get_board`) and `TEST_CASES` (thesis Table 3.2).
"""

from peginsert.envs.catalogue import board_names, get_board, get_part, part_names
from peginsert.envs.mdp import TEST_CASES, InsertionMDP, MDPConfig, ZInitCurriculum
from peginsert.envs.registration import ENV_ID, register_envs
from peginsert.envs.specs import BoardSpec, PartSpec, PinSpec

__all__ = ["ENV_ID", "TEST_CASES", "BoardSpec", "InsertionMDP", "MDPConfig", "PartSpec", "PinSpec", "ZInitCurriculum",
           "board_names", "get_board", "get_part", "make_env", "part_names"]


def make_env(part="part1", board=None, test_case=None, pixels=True, image_size=64, seed=0, device="cpu",
             grasp_noise_mm=None, grasp_noise_deg=None, backend="mujoco", address=None, token=None,
             bridge_timeout_s=10.0, **overrides):
    """The insertion task as a TorchRL env.

    Args:
        part, board: catalogue names (`part1`..`part7`, `block1`..`block6`; `pcb1`, `pcb2`, `pcb3`,
            `pcba1`, `block_board`), spec objects, mappings or YAML paths; `board=None` takes the
            part's default board.
        test_case: 1..7 fixes the initial-pose disturbance (l_xy, l_psi) to thesis Table 3.2.
        pixels, image_size: render the two wrist cameras at image_size x image_size, or (height, width)
            when a pair is given (thesis: 512 x 1024 raw frames, downsampled by ImageDownsample).
        seed: seeds the reset procedure (grasp offset, disturbance); same seed, same trajectory.
        grasp_noise_mm, grasp_noise_deg: in-hand offset range U(-g, g) in xy and yaw (0 disables).
        target_error_mm, target_error_deg (overrides): the board's hidden placement error against the
            programmed target, U(-e, e) in x, y and yaw per episode; `pose` stays relative to the
            programmed target, reward, success and cameras use the real board.
        pose_noise_mm, pose_noise_deg, wrench_noise_n, wrench_noise_nmm (overrides): Gaussian noise std of
            the `pose` observation (per agent step) and of the raw F/T reading (per control period, before
            the 25 Hz filter). All uncertainty draws are seeded by `seed`; 0 disables each.
        backend: "mujoco" (the simulator in this process) or "bridge": the same MDP on this side of the
            robot bridge's four XML-RPC calls (thesis §3.2.1), against a real cell or
            `scripts/serve_cell.py`. `address` (http://HOST:PORT, default http://127.0.0.1:8765) and
            `token` (default: $PEGINSERT_BRIDGE_TOKEN) locate the cell; `bridge_timeout_s` bounds each
            call. The cell-side options (grasp noise, uncertainty, cameras, physics) are the cell's: they
            are checked against what the cell reports, and a mismatch is an error.
        **overrides: MDP (`l_xy_mm`, `l_psi_deg`, `z_init_mm`, `max_steps`, `reward_alpha`, ...),
            admittance (`stiffness`, `damping_ratio`, `inertia`, `rate_hz`), sensor (`ft_cutoff_hz`),
            physics (`physics_timestep`, `friction`), cameras (`camera_tilt_deg`, ...), `curriculum`.
    """
    from peginsert.envs.factory import (
        DEFAULT_GRASP_NOISE_DEG,
        DEFAULT_GRASP_NOISE_MM,
        make_settings,
        use_headless_rendering,
    )

    use_headless_rendering()
    from peginsert.envs.torchrl_env import InsertionEnv

    settings = make_settings(
        part=part, board=board, test_case=test_case, pixels=pixels, image_size=image_size,
        grasp_noise_mm=DEFAULT_GRASP_NOISE_MM if grasp_noise_mm is None else grasp_noise_mm,
        grasp_noise_deg=DEFAULT_GRASP_NOISE_DEG if grasp_noise_deg is None else grasp_noise_deg,
        **overrides,
    )
    return InsertionEnv(settings, seed=seed, device=device,
                        bridge=bridge_options(backend, address, token, bridge_timeout_s))


BACKENDS = ("mujoco", "bridge")


def bridge_options(backend, address, token, timeout_s):
    """The `BridgeBackend` keyword arguments of `make_env`'s backend options (None: in-process)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    if backend == "mujoco":
        if address is not None or token is not None:
            raise ValueError("address and token are options of backend='bridge'; backend='mujoco' runs in-process")
        return None
    from peginsert.envs.bridge_protocol import DEFAULT_ADDRESS

    return {"address": DEFAULT_ADDRESS if address is None else address, "token": token, "timeout_s": timeout_s}


register_envs()
