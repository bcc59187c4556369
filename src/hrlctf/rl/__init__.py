"""Learning: the actor-critic networks, PPO, checkpoints, trained players and evaluation (needs ``torch``:
``pip install -e ".[rl]"``)."""
