"""The robot and the door as a model: the arm's D-H kinematics (`kinematics`), its MJCF generator
(`arm_mjcf`), the door family and its latch (`door`), the scene's names, ids and placement
(`scene_model`) and where the MJCF files are (`assets`).

Layer: robot (pure model, no task). May import numpy, jax, mujoco (model loading and lookups)
and door_rl.validation; nothing else of door_rl.
"""
