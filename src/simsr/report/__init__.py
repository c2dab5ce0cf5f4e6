"""Reports from finished (or running) training runs: ``python -m simsr.report --help``.

Learning curves, a per-task table, and rliable aggregates across tasks (``runs``,
``figures``, ``aggregates``); ``python -m simsr.report tsne`` maps a checkpoint's latents.
"""
