"""The scripted door opening of the paper's §2.4 as a pure-jax plan (see `plan`).

Layer: expert. May import door_rl.robot and door_rl.validation only.
"""

from door_rl.expert.plan import *  # noqa: F401,F403
from door_rl.expert.plan import PHASES, ArmCommand, ExpertConfig, ExpertPlan, ExpertTargets  # noqa: F401
