"""The loop box: the world driven with the expert at the wheel, and what is made of it.

- :mod:`~tinydrive.loop.drive`: :class:`ExpertDrive`, every car steered by its own CVA (Cam-CVA
  under the PID auto-exposure, Cam-VNN at its fixed exposure beside it);
- :mod:`~tinydrive.loop.stream`: the expert scored on that stream against the map;
- :mod:`~tinydrive.loop.generate`: datasets from the world, in the published layout (``sim generate``);
- :mod:`~tinydrive.loop.env`: the gymnasium environment ``tinydrive/Track-v0`` (registered by
  ``import tinydrive``).
"""

from tinydrive.loop.drive import DriveConfig, DriveStep, ExpertDrive

__all__ = ["DriveConfig", "DriveStep", "ExpertDrive"]
