"""The car box: cars driving the track world, and what is recorded from them.

- :mod:`~tinydrive.car.drive`: the in-process fleet; every car steered by its driver
  (:mod:`~tinydrive.car.drivers`: the expert, the student, DAgger) with Cam-CVA under the PID
  auto-exposure and Cam-VNN at its fixed exposure beside it;
- :mod:`~tinydrive.car.stream`: the expert scored on that stream against the map;
- :mod:`~tinydrive.car.generate`: datasets recorded from the world, in the published layout (``sim generate``);
- :mod:`~tinydrive.car.env`: the gymnasium environment ``tinydrive/Track-v0`` (registered by
  ``import tinydrive``);
- :mod:`~tinydrive.car.testdrive`: a model at the wheel for laps, against the expert.

The car knows nothing of the imitation loop (:mod:`tinydrive.loop`): it takes a model and a world.
"""

from tinydrive.car.drive import DriveConfig, DriveStep, ExpertDrive

__all__ = ["DriveConfig", "DriveStep", "ExpertDrive"]
