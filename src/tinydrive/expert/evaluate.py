"""How well the expert does on published recordings (:class:`ExpertScore`).

(On the simulated stream against the map: :func:`tinydrive.car.stream.stream_accuracy`.)

* :func:`published_accuracy` feeds a published split to one expert stream per
  state, frames in file-number order (each state was recorded as one
  continuous run), after taking the flat field from the training split's
  Crossing frames (uniform white, spec section 6).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tinydrive.data.dataset import Dataset
from tinydrive.errors import DatasetError
from tinydrive.expert.cva import CVA, CVAConfig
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


def published_accuracy(dataset: Dataset, split: str = "test", calibration_split: str = "training",
                       config: CVAConfig | None = None) -> ExpertScore:
    """Run the expert over a published split, one stream per state in file-number order.

    The flat field is the p90 of the ``calibration_split``'s Crossing frames
    (never the scored split unless asked). ``config`` defaults to
    ``CVAConfig(input="published")``: the lookup table is inverted first.

    Raises:
        DatasetError: the dataset lacks the split or its calibration split has no Crossing frames.
    """
    config = config or CVAConfig(input="published")
    scored = dataset.split(split)
    calib = dataset.split(calibration_split)
    white = calib.lines[calib.states == STATE_INDEX["Crossing"]]
    if len(white) == 0:
        raise DatasetError(f"{dataset.name}: the {calibration_split!r} split has no Crossing frames to take the "
                           f"expert's flat field from")
    confusion = np.zeros((NUM_STATES, NUM_STATES), dtype=np.int64)
    order = scored.stream_order()
    for state in range(NUM_STATES):
        rows = order[scored.states[order] == state]
        if rows.size == 0:
            continue
        cva = CVA(1, config)
        cva.calibrate(white)
        predicted = [cva.update(line[None, :])[0][0] for line in scored.lines[rows]]
        confusion += confusion_matrix(scored.states[rows], predicted)
    return ExpertScore(confusion)
