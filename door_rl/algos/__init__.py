"""Learners and the pieces they share.

`networks`, `normalizer`, `rollout` and `gae` are common to every on-policy learner; an
algorithm module (`ppo`) adds only its loss and update. See `door_rl.train` for the outer loop.
"""
