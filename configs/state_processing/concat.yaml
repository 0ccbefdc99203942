# §4.6 variant 2: pose, twist, wrench concatenated by the env (StateGrouping "concat" in a
# TransformedEnv) into one `state` modality with one encoder.
name: concat
mode: concat
state_keys: [state]
