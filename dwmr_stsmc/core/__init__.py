"""The paper's math without ROS: standard library and numpy only.

Modules: :mod:`geometry` (tracking error (10), error dynamics (9)), :mod:`controllers`
(surfaces (12), STSMC (25), FOSMC-BL (27), Kanayama), :mod:`gains` (condition (26)),
:mod:`trajectories` (reference (8)), :mod:`plant` (Powerbot (2), (5)-(7), psi (3)),
:mod:`closed_loop` and :mod:`metrics` (Table 1), :mod:`timed_path` (the reference as the
controller receives it), :mod:`run_config` (the one record of a run), :mod:`params` (one
check for every tunable), :mod:`paper` (the published figures). Subpackages:
:mod:`timeparam` (untimed paths made timed: the path's shape and its speed profile) and
:mod:`batch` (many closed loops at once, bit for bit the scalar one).

A plant that needs more than numpy (a physics engine) does not belong here: it lives beside
the nodes' and tools' code and takes the same records (:class:`plant.PowerbotParams`).
"""
