"""Tools every layer may use to keep its files: atomic, verified checkpoints and the names of a
run folder's files (`checkpoint`). Below every other layer, so that perception keeps its
detector's checkpoints without depending on the training layer.

Layer: io (imports nothing of door_rl).
"""
