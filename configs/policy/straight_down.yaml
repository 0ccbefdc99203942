# Thesis §3.5.5 "Straight down": no xy / yaw motion, z force-controlled at 2 N (hybrid force/motion).
# Instantiated with _partial_: the evaluation adds the env's action_limits and stiffness_z per env.
_target_: peginsert.components.baselines.StraightDown
_partial_: true
force_target_n: 2.0
force_kp: 0.5
force_ki: 0.5
position_gain: 1.0
track_waypoints: true
