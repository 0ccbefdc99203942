# Thesis §3.4 architecture with a small CNN for a 2-core CPU (64x64 cameras).
_target_: peginsert.components.sac.make_sac_modules
_partial_: true          # called with the env's observation and action specs at run time
image_keys: [camera_0, camera_1]
state_keys: [pose, twist, wrench]
image_channels: [16, 32, 32, 32]
image_out: 128
state_out: 64
hidden: [512, 512]
log_std_bounds: [-11.5, 1.6]
log_std_mapping: softclamp   # starts near sigma 0.8 (the tanh mapping starts at 0.007: no exploration)
