# @package env
# A cell where perception is needed (thesis §3.5.3: feeding system, tray grasps, PCB clamping).
# Placement error and grasp offset: the issue's figures (±2 mm / ±3 deg PCB clamping, ±0.5 mm / ±3 deg
# universal-finger grasp from a tray) - beyond the leads' capture range (~0.3-1 mm, DESIGN.md probe).
grasp_noise_mm: 0.5
grasp_noise_deg: 3.0
target_error_mm: 2.0
target_error_deg: 3.0
# Pose noise: the UR5e of the thesis' cell (§3.2.2) has a pose repeatability of ±0.03 mm (UR5e technical
# specification, ISO 9283); used here as the std of the observed position. Orientation: 0.02 deg, the
# same ±0.03 mm over the ~85 mm from the wrist flange to the TCP (atan(0.03/85)).
pose_noise_mm: 0.03
pose_noise_deg: 0.02
# F/T noise: the thesis' ATI Axia80 (§3.2.2). Its datasheet resolution is of the order of 0.1 N in force
# and 5 N mm (0.005 Nm) in torque; used as the std of the raw 500 Hz reading, before the 25 Hz filter
# (which leaves ~0.4 of it: sqrt((1-b)/(1+b)), b = 0.73). Values from the datasheet, not measured here.
wrench_noise_n: 0.1
wrench_noise_nmm: 5.0
# Cameras: 64 px with a 30 deg field of view, tilted 45 deg (thesis mount: 42 / 30). Measured by
# `python scripts/camera_resolution.py` (results/camera_resolution/): 0.65 mm/px at the target instead of
# 0.93, a 2 mm error moves the board 3.1 px instead of 2.2 px, and at 45 deg the target pads are visible
# below the part body instead of half hidden behind it. Same render and learner cost (still 64 px).
camera_fovy_deg: 30.0
camera_tilt_deg: 45.0
