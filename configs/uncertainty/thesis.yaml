# @package env
# The calibrated thesis cell (README "Calibration"): only a small in-hand grasp offset, inside the leads'
# passive capture range; no placement error, no sensor noise. A pose servo solves every test case here,
# so use it to reproduce the thesis' tables, not to rank perception methods.
grasp_noise_mm: 0.3
grasp_noise_deg: 2.0
target_error_mm: 0.0
target_error_deg: 0.0
pose_noise_mm: 0.0
pose_noise_deg: 0.0
wrench_noise_n: 0.0
wrench_noise_nmm: 0.0
