"""The learned observation models: networks, training, checkpoints, evaluation and closed-loop callbacks."""
