"""The paper's math without ROS: standard library and numpy only.

Modules: :mod:`geometry` (tracking error (10), error dynamics (9)), :mod:`controllers`
(surfaces (12), STSMC (25), FOSMC-BL (27), Kanayama), :mod:`gains` (condition (26)),
:mod:`trajectories` (reference (8)), :mod:`plant` (Powerbot (2), (5)-(7), psi (3)),
:mod:`closed_loop` and :mod:`metrics` (Table 1).
"""
