"""The jobs box: the pipelines that run the other boxes end to end into one run directory.

- :mod:`~tinydrive.jobs.pipeline`: ``tinydrive demo`` (the main job) and ``tinydrive reproduce``;
- :mod:`~tinydrive.jobs.sweep`: training sweeps, locally or on Ray.
"""
