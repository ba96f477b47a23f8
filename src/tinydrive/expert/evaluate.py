"""How well the expert does on published recordings (:class:`ExpertScore`).

(On the simulated stream against the map: :func:`tinydrive.car.stream.stream_accuracy`.)

* :func:`published_accuracy` feeds a published split to one expert stream per
  state, frames in file-number order (each state was recorded as one
  continuous run), with the flat field of the configuration (a calibration
  file's) or else the one taken from the training split's Crossing frames
  (uniform white, spec section 6).
* :func:`split_accuracy` does the same on a split already loaded, with a given
  flat field (what ``tinydrive expert calibrate`` scores its choices with).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tinydrive.data.dataset import Dataset, Split
from tinydrive.errors import DatasetError
from tinydrive.expert.cva import CVA, CVAConfig, run_streams
from tinydrive.states import NUM_STATES, STATE_INDEX, STATES, confusion_matrix, recall


@dataclass
class ExpertScore:
    """A confusion matrix (rows: truth, columns: expert) and what follows from it."""

    confusion: np.ndarray
    off_track: float = 0.0  # fraction of frames with the car off the track surface (stream only)

    @property
    def frames(self) -> int:
        """Number of frames scored."""
        return int(self.confusion.sum())

    @property
    def accuracy(self) -> float:
        """Fraction of frames where the expert's state is the true one."""
        return float(np.trace(self.confusion) / max(1, self.confusion.sum()))

    def per_state(self) -> dict[str, float | None]:
        """Recall per true state (None where a state has no frames)."""
        return recall(self.confusion)

    def to_json(self) -> dict:
        """Accuracy, frames, per-state recall and the confusion matrix."""
        return {"accuracy": self.accuracy, "frames": self.frames, "off_track": self.off_track,
                "per_state": self.per_state(),
                "confusion": self.confusion.tolist(), "states": list(STATES)}


def state_streams(split: Split) -> list[np.ndarray]:
    """The row indices of each state's stream in ``split`` (file-number order), one array per state."""
    order = split.stream_order()
    return [order[split.states[order] == state] for state in range(NUM_STATES)]


def split_accuracy(split: Split, config: CVAConfig, gain: np.ndarray | None = None) -> ExpertScore:
    """The expert on ``split``, one stream per state from its start, with the flat field ``gain`` (default: the
    configuration's, else none)."""
    if gain is None:
        gain = CVA(1, config).gain[0]
    confusion = np.zeros((NUM_STATES, NUM_STATES), dtype=np.int64)
    rows = [r for r in state_streams(split) if r.size]
    for r, predicted in zip(rows, run_streams(config, gain, [split.lines[r] for r in rows])):
        confusion += confusion_matrix(split.states[r], predicted)
    return ExpertScore(confusion)


def crossing_flat_field(split: Split, config: CVAConfig, where: str = "the split") -> np.ndarray:
    """The flat field (:meth:`CVA.calibrate`) from the Crossing frames of ``split``.

    Raises:
        DatasetError: the split has no Crossing frames.
    """
    white = split.lines[split.states == STATE_INDEX["Crossing"]]
    if len(white) == 0:
        raise DatasetError(f"{where} has no Crossing frames to take the expert's flat field from")
    cva = CVA(1, config)
    cva.calibrate(white)
    return cva.gain[0]


def published_accuracy(dataset: Dataset, split: str = "test", calibration_split: str = "training",
                       config: CVAConfig | None = None) -> ExpertScore:
    """Run the expert over a published split, one stream per state in file-number order.

    The flat field is the configuration's (a calibration file's) or else the p90 of the
    ``calibration_split``'s Crossing frames (never the scored split unless asked). ``config`` defaults to
    ``CVAConfig(input="published")``: the lookup table is inverted first.

    Raises:
        DatasetError: the dataset lacks the split, or the configuration has no flat field and its calibration
            split has no Crossing frames.
    """
    config = config or CVAConfig(input="published")
    scored = dataset.split(split)
    if config.flat_field is not None:
        gain = np.asarray(config.flat_field, dtype=np.float32)
    else:
        gain = crossing_flat_field(dataset.split(calibration_split), config,
                                   f"{dataset.name}: the {calibration_split!r} split")
    return split_accuracy(scored, config, gain)
