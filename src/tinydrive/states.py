"""The seven track states: one definition used everywhere.

The class index is the position in the sorted list of the published folder
names, which is the order in which the authors' code (torchvision
``ImageFolder``) numbers them, so their checkpoints map 1:1 onto ours.
The paper's own names (GoStraight, TurnLeft, ...) are display aliases.
"""

from __future__ import annotations

import numpy as np

from tinydrive.errors import UnknownStateError

#: Pixels per line scan: the MLX75306's 142 pixels + 1, as in the published
#: files (data README; reference/track-camera-expert.md).
LINE_WIDTH = 143

#: Published folder names, in class-index order (sorted, as ImageFolder does).
STATES: tuple[str, ...] = (
    "Crossing",
    "EndSpeedLimit",
    "FinishLine",
    "LeftTurn",
    "RightTurn",
    "StartSpeedLimit",
    "Straight",
)
NUM_STATES = len(STATES)
STATE_INDEX: dict[str, int] = {name: i for i, name in enumerate(STATES)}

#: The names used in the paper's text and figures (reference/paper.tex).
PAPER_NAMES: dict[str, str] = {
    "Crossing": "Crossing",
    "EndSpeedLimit": "EndSpeedLimit",
    "FinishLine": "FinishLine",
    "LeftTurn": "TurnLeft",
    "RightTurn": "TurnRight",
    "StartSpeedLimit": "StartSpeedLimit",
    "Straight": "GoStraight",
}

#: The state a left-right mirrored line shows (used by mirroring augmentation).
MIRROR: dict[str, str] = {name: name for name in STATES} | {
    "LeftTurn": "RightTurn",
    "RightTurn": "LeftTurn",
}
MIRROR_INDEX: tuple[int, ...] = tuple(STATE_INDEX[MIRROR[s]] for s in STATES)

_ALIASES: dict[str, int] = {}
for _name, _i in STATE_INDEX.items():
    _ALIASES[_name.lower()] = _i
    _ALIASES[PAPER_NAMES[_name].lower()] = _i


def state_index(name: str | int) -> int:
    """Return the class index of a state given by folder name, paper alias or index.

    Raises:
        UnknownStateError: if ``name`` is none of the seven states.
    """
    if isinstance(name, int):
        if 0 <= name < NUM_STATES:
            return name
        raise UnknownStateError(f"state index {name} is out of range: expected 0..{NUM_STATES - 1}")
    try:
        return _ALIASES[name.strip().lower()]
    except KeyError:
        raise UnknownStateError(
            f"unknown state {name!r}: expected one of {', '.join(STATES)}"
            f" (or the paper's names {', '.join(PAPER_NAMES[s] for s in STATES)})"
        ) from None


def display_name(state: str | int) -> str:
    """Return the paper's name of a state (e.g. 'GoStraight' for 'Straight')."""
    return PAPER_NAMES[STATES[state_index(state)]]


def confusion_matrix(states: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Return the ``NUM_STATES x NUM_STATES`` int64 counts: row = true state, column = predicted state.

    The one confusion matrix of tinydrive (the student's and the expert's).
    """
    states = np.asarray(states, dtype=np.int64).ravel()
    predicted = np.asarray(predicted, dtype=np.int64).ravel()
    return np.bincount(states * NUM_STATES + predicted, minlength=NUM_STATES * NUM_STATES).reshape(
        NUM_STATES, NUM_STATES)


def recall(confusion: np.ndarray) -> dict[str, float | None]:
    """Return per true state the fraction of its rows predicted as it (recall), None for a state without rows.

    ``confusion`` is a :func:`confusion_matrix` (row = true state); the one per-state recall of tinydrive (the
    student's per seed and the expert's).
    """
    confusion = np.asarray(confusion)
    rows = confusion.sum(axis=1)
    return {state: (float(confusion[i, i] / rows[i]) if rows[i] else None) for i, state in enumerate(STATES)}
