"""The seven states: one order, the authors' ImageFolder order, with the paper's names as aliases."""

import pytest

from tinydrive.errors import UnknownStateError
from tinydrive.states import MIRROR_INDEX, STATES, display_name, state_index


def test_class_index_is_the_sorted_folder_order():
    assert STATES == ("Crossing", "EndSpeedLimit", "FinishLine", "LeftTurn", "RightTurn", "StartSpeedLimit",
                      "Straight")
    assert list(STATES) == sorted(STATES)
    assert [state_index(s) for s in STATES] == list(range(7))


def test_paper_names_are_aliases_for_display():
    assert state_index("GoStraight") == state_index("Straight") == 6
    assert state_index("turnleft") == 3
    assert display_name("RightTurn") == "TurnRight"
    assert display_name(6) == "GoStraight"


def test_mirroring_swaps_only_the_turns():
    swapped = {STATES[i]: STATES[j] for i, j in enumerate(MIRROR_INDEX) if i != j}
    assert swapped == {"LeftTurn": "RightTurn", "RightTurn": "LeftTurn"}


def test_unknown_state_is_a_clear_error():
    with pytest.raises(UnknownStateError, match="unknown state 'Parking'.*Crossing"):
        state_index("Parking")
    with pytest.raises(UnknownStateError, match="out of range"):
        state_index(7)
