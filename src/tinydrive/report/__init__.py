"""The report box: it only renders documents and figures from results that other boxes wrote.

- :mod:`~tinydrive.report.document`: ``report.md`` and a self-contained ``report.html`` of a demo or
  reproduce run directory;
- :mod:`~tinydrive.report.loop`: the closed loop's figures (the paper's Fig. 3A and 3B) and table;
- :mod:`~tinydrive.report.realism`: the simulated sets against the published ones, per state;
- :mod:`~tinydrive.report.show`: what the car sees (the track map and a waterfall of both cameras).

The jobs that produce the results (``demo``, ``reproduce``, ``sweep``) live in :mod:`tinydrive.jobs`.
"""
