# Table A.1: prioritized replay, alpha 0.6, beta 0.4, 50k transitions, batch 128; frames stored once.
_target_: peginsert.components.replay.FrameOncePrioritizedReplayBuffer
image_keys: [camera_0, camera_1]
capacity: 50000
alpha: 0.6
beta: 0.4
batch_size: 128
storage: tensor          # tensor | memmap (set scratch_dir for memmap)
