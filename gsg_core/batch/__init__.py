"""``gsg batch``: many scenes × config variants, each job a gsg run (and its update and
evaluations) in its own folder, run on Ray or one by one, gathered into tables.

- :mod:`gsg_core.batch.jobs`: the jobs file (YAML) -> the list of :class:`~gsg_core.batch.jobs.Job`
- :mod:`gsg_core.batch.steps`: what one step of a job does and which numbers it reports
- :mod:`gsg_core.batch.job`: one job in its folder (the function a Ray task runs)
- :mod:`gsg_core.batch.folders`: where a batch may write (gsg's output rules for ``--out DIR``)
- :mod:`gsg_core.batch.runner`: the jobs on Ray or in this process, skipping finished ones
- :mod:`gsg_core.batch.tables`: the results gathered into one table per step (JSON, CSV, Markdown)

The format and the cluster set-up are in docs/batch.md.
"""
