# The programmed robot that trusts its target (issue 8): servo x, y, yaw to the observed target (pose = 0),
# then press at 2 N with the same force loop as the other baselines. What the pose alone achieves.
_target_: peginsert.components.baselines.PoseServo
_partial_: true
align_tol_mm: 0.2
align_tol_deg: 0.5
force_target_n: 2.0
force_kp: 0.5
force_ki: 0.5
position_gain: 1.0
