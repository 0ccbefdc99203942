# Pose, twist and wrench only, each through the projection layer (dense + LayerNorm + tanh, 64).
_target_: peginsert.components.sac.make_sac_modules
_partial_: true
image_keys: []
state_keys: [pose, twist, wrench]
state_out: 64
hidden: [512, 512]
log_std_bounds: [-11.5, 1.6]
log_std_mapping: softclamp   # starts near sigma 0.8 (the tanh mapping starts at 0.007: no exploration)
