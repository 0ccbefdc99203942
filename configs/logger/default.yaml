backends: [csv, tensorboard]
