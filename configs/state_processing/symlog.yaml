# §4.6 variant 3: concatenated as `concat`, then symlog (eq. 4.21), one encoder.
name: symlog
mode: concat_symlog
state_keys: [state]
