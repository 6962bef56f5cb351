"""The whole door opening with perception in the loop: the sequence on one robot (`sequence`:
align, look, locate, open; its trials on the stand-in robot and the demo) and the same sequence
batched over MJX worlds (`batched`).

    from door_rl import mission
    result = mission.run_mission(driver, policy, detector)        # door_rl.mission.sequence
    from door_rl.mission import batched
    summary = batched.run_batched("trained/door_open_ppo", doors=16)

The package's names are `sequence`'s (`mission.run_mission`, `mission.MissionConfig`, ...).

Layer: mission (the top: may import every layer but the command line).
"""

from door_rl.mission.sequence import *  # noqa: F401,F403 (the sequence's names, as before the package)
from door_rl.mission.sequence import __all__  # noqa: F401
