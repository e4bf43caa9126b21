# Sutton's puddle world (hrl_trpo/envs/puddle.py): start (0.2, 0.5), two equally good routes;
# 200-step limit registered with the env (set max_episode_steps here to override)
defaults:
  - env_schema
  - _self_

id: PuddleWorld-v0
