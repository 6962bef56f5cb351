"""The scene in plain MuJoCo on the CPU (`scene.DoorScene`) and the scripted opening run in it
(`scripted_episode.run_scripted_opening`).

Layer: sim. May import door_rl.robot, door_rl.expert and door_rl.validation; nothing of the MJX
tasks, the learners or the training layer.
"""

from door_rl.robot.scene_model import (BASE_JOINTS, COLLISION_PAIRS, FINGER_JOINTS, GRASP_PAIRS, Q_HOME,  # noqa: F401
                                       Placement, SceneIds, door_root_pose)
from door_rl.sim.scene import DoorScene, EpisodeRanges  # noqa: F401
from door_rl.sim.scripted_episode import EpisodeSummary, run_scripted_opening, scene_state  # noqa: F401
