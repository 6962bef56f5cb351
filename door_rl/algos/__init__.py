"""Learners and the pieces they share.

`networks`, `normalizer`, `rollout` and `gae` are common to every on-policy learner; an
algorithm module (`ppo`) adds only its loss and update. See `door_rl.training` for the outer loop.

Layer: algos (the learners; may import door_rl.algos and door_rl.validation, no environment).
"""
