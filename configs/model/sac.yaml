# Thesis §3.4: CNN 32-64-128-256 (LayerNorm + SiLU, spatial softmax, projection to 128), states to 64.
_target_: peginsert.components.sac.make_sac_modules
_partial_: true
image_keys: [camera_0, camera_1]
state_keys: [pose, twist, wrench]
image_channels: [32, 64, 128, 256]
image_out: 128
state_out: 64
hidden: [512, 512]
log_std_bounds: [-11.5, 1.6]
log_std_mapping: softclamp   # starts near sigma 0.8 (the tanh mapping starts at 0.007: no exploration)
