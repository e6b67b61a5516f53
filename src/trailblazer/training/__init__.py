"""Learning costmaps from demonstrations through the differentiable A* (imports torch).

:mod:`~trailblazer.training.dataset` (samples: feature crop, start, goal, expert path map),
:mod:`~trailblazer.training.trainer` (the paper's loss, optimiser, schedule, checkpoints),
:mod:`~trailblazer.training.plots` (loss curves as matplotlib Figures).
"""
