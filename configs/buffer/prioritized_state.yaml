# Table A.1 prioritized replay for state-only agents (no frames to de-duplicate): TorchRL's PER as is.
_target_: torchrl.data.TensorDictPrioritizedReplayBuffer
alpha: 0.6
beta: 0.4
batch_size: 128
priority_key: td_error
storage:
  _target_: torchrl.data.LazyTensorStorage
  max_size: 50000
