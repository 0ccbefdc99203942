# make_env keyword arguments of the training env (the evaluation uses test_case=1..7 instead).
part: part1
board: null            # null: the part's default board
pixels: true
image_size: 64
# grasp_noise_mm / grasp_noise_deg and the uncertainty keys: set by the `uncertainty` group (thesis|realistic|hard)
# The thesis' training protocol (§3.5.1): small disturbances, so test cases 2-7 (up to 10 mm / 15 deg) test
# robustness. `env=train_wide` trains at 10 mm / 15 deg instead, covering every test case.
l_xy_mm: 2.0
l_psi_deg: 3.0
curriculum: true       # z_init 2 -> 30 mm, +4 mm after every 100 consecutive successes (§3.5.1)
