# Thesis §3.5.5 "Random search", eq. 3.5: per-step xy displacement k * U(-1, 1), z force-controlled at 2 N.
_target_: peginsert.components.baselines.RandomSearch
_partial_: true
step_x_mm: 0.5
step_y_mm: 0.5
seed: 0  # reseeded per trial by the evaluation (trial seed)
force_target_n: 2.0
force_kp: 0.5
force_ki: 0.5
position_gain: 1.0
track_waypoints: true
