"""Evaluation: accuracy, per-state recall, confusion matrix, mean and std over seeds, deduplication."""

from __future__ import annotations

import numpy as np
import pytest

from tinydrive.data.dataset import Split, row_hashes
from tinydrive.errors import RunError
from tinydrive.nets import build
from tinydrive.train.evaluate import confusion_matrix, evaluate_split


class _Always:
    """A stand-in model (a Predictor) that always predicts one state."""

    def __init__(self, state):
        self.state = state

    def predict(self, lines):
        return np.full(len(lines), self.state)


def _split(states):
    rng = np.random.default_rng(0)
    lines = rng.integers(0, 256, (len(states), 143)).astype(np.uint8)
    return Split(lines, np.array(states), [f"D/test/x/{i}Image.jpeg" for i in range(len(states))],
                 np.arange(len(states)))


def test_confusion_rows_are_true_states_and_columns_predictions():
    m = confusion_matrix(np.array([0, 0, 3, 6]), np.array([0, 5, 3, 0]))
    assert m[0, 0] == 1 and m[0, 5] == 1 and m[3, 3] == 1 and m[6, 0] == 1 and m.sum() == 4


def test_accuracy_per_state_and_seed_statistics():
    split = _split([6, 6, 6, 3])
    result = evaluate_split({0: _Always(6), 1: _Always(3)}, split, "D", "D", "test").to_json()
    assert result["accuracy_per_seed"] == {"0": 0.75, "1": 0.25}
    assert result["accuracy_mean"] == pytest.approx(0.5)
    assert result["accuracy_std"] == pytest.approx(np.std([0.75, 0.25], ddof=1))
    assert result["per_state"]["Straight"]["accuracy_per_seed"] == [1.0, 0.0]
    assert result["per_state"]["LeftTurn"]["n"] == 1
    assert result["confusion"][6][6] == 3 and result["confusion"][6][3] == 3


def test_dedupe_drops_rows_seen_in_training_and_says_how_many():
    split = _split([0, 1, 2, 3])
    seen = row_hashes(split.lines[[1, 3]])
    result = evaluate_split({0: build("vnn1", 0)}, split, "D", "D", "test", train_hashes=seen).to_json()
    assert result["n"] == 2 and result["dedupe"] == {"used": True, "dropped": 2}
    with pytest.raises(RunError, match="no test rows left"):
        evaluate_split({0: build("vnn1", 0)}, split, "D", "D", "test", train_hashes=row_hashes(split.lines))
