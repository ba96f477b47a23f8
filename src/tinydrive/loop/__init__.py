"""The loop box: the imitation loop of the paper, and its replay on the published recordings.

- :mod:`~tinydrive.loop.imitation`: collect with a car (:mod:`tinydrive.car`), keep the frames a rule
  picks, retrain from scratch, quantize, deploy, drive again, point after point;
- :mod:`~tinydrive.loop.schedule`: the points and their environments (presets and YAML files);
- :mod:`~tinydrive.loop.rules`: the keep rules (disagreement, low confidence, ...);
- :mod:`~tinydrive.loop.store`: the sample store (SQLite) the kept frames go to;
- :mod:`~tinydrive.loop.wheel`: a point's student at the wheel of the car, recorded in the run;
- :mod:`~tinydrive.loop.replay`: the loop replayed on the published recordings.
"""
