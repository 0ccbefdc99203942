# @package env
# `realistic` with a large clamping error (±5 mm / ±7 deg): the programmed target is off by more than a
# lead pitch of the smallest parts (2.5 mm), so the holes must be found from the cameras. Other values as realistic.
grasp_noise_mm: 0.5
grasp_noise_deg: 3.0
target_error_mm: 5.0
target_error_deg: 7.0
pose_noise_mm: 0.03
pose_noise_deg: 0.02
wrench_noise_n: 0.1
wrench_noise_nmm: 5.0
# Cameras: 64 px with a 30 deg field of view, tilted 45 deg (thesis mount: 42 / 30). Measured by
# `python scripts/camera_resolution.py` (results/camera_resolution/): 0.65 mm/px at the target instead of
# 0.93, a 2 mm error moves the board 3.1 px instead of 2.2 px, and at 45 deg the target pads are visible
# below the part body instead of half hidden behind it. Same render and learner cost (still 64 px).
camera_fovy_deg: 30.0
camera_tilt_deg: 45.0
