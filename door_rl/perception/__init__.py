"""Handle recognition and positioning: camera model, distance fit and 3-D handle position.

`camera` holds the pinhole intrinsics of the scene's cameras (one source for rendering and
positioning); `positioning` reproduces the paper's box-length-ratio distance fit (K = a·D^b)
and turns a detected box into the handle's position in the robot's frame.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""
