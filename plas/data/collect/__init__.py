"""plas-collect: D4RL-style datasets made here with D4RL's recipe (SAC from stable-baselines3), in D4RL's
layout."""
