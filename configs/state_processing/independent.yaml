# §4.6 variant 1 (the thesis' MVDeepMDP): pose, twist and wrench are separate modalities, each with
# its own encoder. No env transform.
name: independent
mode: independent                 # peginsert.components.transforms.StateGrouping mode
state_keys: [pose, twist, wrench] # the model's state modalities after the env transform
