"""Learning runs: the CE-Q team (or the baseline) trained on the discrete game, no physics."""
