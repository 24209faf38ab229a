"""The learned observation models: nets, training, checkpoints, evaluation, loop callbacks."""
