"""The discrete coverage game of the paper and the distributed CE-Q agents (no physics)."""
