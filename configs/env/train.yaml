# make_env keyword arguments of the training env (the evaluation uses test_case=1..7 instead).
part: part1
board: null            # null: the part's default board
pixels: true
image_size: 64
grasp_noise_mm: null   # null: the calibrated default (README)
grasp_noise_deg: null
l_xy_mm: 10.0          # initial-pose disturbance while training: covers every test case (Table 3.2)
l_psi_deg: 15.0
curriculum: true       # z_init 2 -> 30 mm, +4 mm after every 100 consecutive successes (§3.5.1)
