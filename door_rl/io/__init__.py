"""Tools every layer may use to keep its files: atomic, verified checkpoints and the names of a
run folder's files (`checkpoint`); records as JSON and markdown tables with the command, machine
and date they came from (`records`); the kept models the commands default to (`bundled`). Below every other layer, so that perception keeps its
detector's checkpoints without depending on the training layer.

Layer: io (imports nothing of door_rl).
"""
