# Thesis §3.5.5 "Spiral search", eq. 3.6: per-step displacement r_n (cos theta_n, sin theta_n),
# theta_n = n * angle_step_rad, r_n = radius_step_mm * theta_n; z force-controlled at 2 N.
_target_: peginsert.components.baselines.SpiralSearch
_partial_: true
angle_step_rad: 0.5
radius_step_mm: 0.25
force_target_n: 2.0
force_kp: 0.5
force_ki: 0.5
position_gain: 1.0
track_waypoints: true
