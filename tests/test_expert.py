"""The expert (CVA): its rules on clean lines, its temporal context, and how it fails at low contrast."""

from __future__ import annotations


import numpy as np
import pytest

from tinydrive.data import load_dataset
from tinydrive.errors import SimError
from tinydrive.expert import CVA, AutoExposure, CVAConfig
from tinydrive.expert.cva import UNIFORM
from tinydrive.expert.evaluate import published_accuracy
from tinydrive.car.stream import fixed_exposure, stream_accuracy
from tinydrive.sim.camera import SceneRanges
from tinydrive.sim.world import VectorWorld, WorldConfig
from tinydrive.states import STATE_INDEX as S

WHITE, FLOOR, TAPE = 200.0, 80.0, 6.0


def line(*dark: tuple[int, int], floor_left: int = 0, floor_right: int = 143, white: float = WHITE) -> np.ndarray:
    """A clean raw line: floor outside [floor_left, floor_right), white inside, tape on the given pixel ranges."""
    x = np.full(143, FLOOR)
    x[floor_left:floor_right] = white
    for lo, hi in dark:
        x[lo:hi] = TAPE
    x[0] = 255
    return np.clip(np.round(x), 0, 255).astype(np.uint8)


STRAIGHT = line((28, 32), (112, 116), floor_left=28, floor_right=116)
LEFT_TURN = line((100, 104), floor_right=104)
RIGHT_TURN = line((40, 44), floor_left=40)
CROSSING = line()
START = line((28, 32), (112, 116), (39, 47), (54, 62), (69, 77), (84, 92), (99, 107), floor_left=28, floor_right=116)
END = line((28, 32), (112, 116), (51, 59), (68, 76), (85, 93), floor_left=28, floor_right=116)
FINISH = line((28, 32), (112, 116), (50, 65), (79, 94), floor_left=28, floor_right=116)


@pytest.mark.parametrize("name,lane,state", [
    ("straight", STRAIGHT, "Straight"), ("left", LEFT_TURN, "LeftTurn"), ("right", RIGHT_TURN, "RightTurn"),
    ("start", START, "StartSpeedLimit"), ("end", END, "EndSpeedLimit"), ("finish", FINISH, "FinishLine")])
def test_per_frame_rules_recognise_clean_lines(name, lane, state):
    assert CVA().analyse(lane[None]).decision[0] == S[state]


def test_a_uniform_white_line_is_uniform_and_centres_are_on_the_track():
    cva = CVA()
    assert cva.analyse(CROSSING[None]).decision[0] == UNIFORM
    centre = cva.analyse(STRAIGHT[None]).centre_px[0]
    assert abs(centre - 72) <= 2  # between the inner sides of the edge lines at 32 and 112


def test_crossing_only_after_straight_otherwise_lost_and_held():
    cva = CVA()
    for _ in range(5):
        cva.update(STRAIGHT)
    states = [cva.update(CROSSING)[0] for _ in range(2)]
    assert states[-1] == S["Crossing"]  # the 3-frame vote needs two uniform frames
    cva = CVA(config=CVAConfig(crossing_memory_frames=10))
    for _ in range(30):
        cva.update(LEFT_TURN)
    states = [cva.update(CROSSING)[0] for _ in range(5)]
    assert states == [S["LeftTurn"]] * 5  # uniform without a Straight before it: lost, the last state held
    assert cva.output[0] == S["LeftTurn"]


def test_markings_latch_while_half_their_stripes_are_in_view():
    cva = CVA()
    for _ in range(3):
        cva.update(STRAIGHT)
    for _ in range(3):
        state, _ = cva.update(START)
    assert state == S["StartSpeedLimit"]
    # three of the five stripes (off-centre): still StartSpeedLimit, not EndSpeedLimit
    partial = line((28, 32), (112, 116), (69, 77), (84, 92), (99, 107), floor_left=28, floor_right=116)
    assert cva.update(partial)[0] == S["StartSpeedLimit"]
    for _ in range(3):
        state, _ = cva.update(STRAIGHT)
    assert state == S["Straight"]


def test_absolute_contrast_gate_loses_the_edges_of_a_dim_line():
    # the same Straight at a quarter of the light: edges below the DN gate
    dim = line((28, 32), (112, 116), floor_left=28, floor_right=116, white=WHITE / 4)
    dim[1:28] = FLOOR / 4
    dim[116:] = FLOOR / 4
    assert CVA().analyse(dim[None]).decision[0] != S["Straight"]


def test_bad_shapes_are_clear_errors():
    with pytest.raises(SimError, match=r"lines have shape \(2, 143\): expected \(3, 143\)"):
        CVA(3).update(np.zeros((2, 143), np.uint8))
    with pytest.raises(SimError, match="calibration lines have shape"):
        CVA(1).calibrate(np.zeros((10, 140), np.uint8))
    with pytest.raises(SimError, match="too dark"):
        CVA(1).calibrate(np.zeros((10, 143), np.uint8))


def test_auto_exposure_settles_at_the_target_in_any_light():
    for light in (50.0, 150.0):
        w = VectorWorld(4, WorldConfig().with_scene(SceneRanges.nominal().with_light(light)), seed=0)
        ae = AutoExposure(4)
        f = w.reset()
        w.expert_exposure_ms[:] = ae.exposure_ms
        f = w.observe()
        for _ in range(60):
            f = w.step(expert_exposure_ms=ae.update(f.expert))
        p90 = np.percentile(f.expert[:, 2:141], 90, axis=1)
        assert np.all(np.abs(p90 - 200) < 25), (light, p90)
        assert np.allclose(f.expert_exposure_ms, 200 / light, rtol=0.25)


NOMINAL = WorldConfig().with_scene(SceneRanges.nominal())


@pytest.mark.slow
def test_expert_is_99_percent_right_with_auto_exposure_and_at_2ms_and_worse_at_1ms():
    """The issue's claim on the stream in nominal light (32 cars x 4000 frames, 128,000 frames)."""
    auto = stream_accuracy(NOMINAL, cars=32, frames=4000, seed=0).accuracy
    world, drive = fixed_exposure(2.0, world_config=NOMINAL)
    fixed2 = stream_accuracy(world, drive, cars=32, frames=4000, seed=0).accuracy
    world, drive = fixed_exposure(1.0, world_config=NOMINAL)
    fixed1 = stream_accuracy(world, drive, cars=32, frames=1000, seed=0).accuracy
    assert auto >= 0.99, auto
    assert fixed2 >= 0.99, fixed2
    assert fixed1 < auto - 0.05, (fixed1, auto)


def test_expert_does_worse_at_1ms_than_with_auto_exposure_on_a_short_drive():
    auto = stream_accuracy(NOMINAL, cars=8, frames=600, seed=3).accuracy
    world, drive = fixed_exposure(1.0, world_config=NOMINAL)
    fixed1 = stream_accuracy(world, drive, cars=8, frames=600, seed=3).accuracy
    assert auto > 0.95
    assert fixed1 < auto - 0.05


def test_expert_on_published_test_sets_is_worst_at_1ms(published):
    acc = {}
    for name in ("Dset-2.0", "Dset-1.5", "Dset-1.0"):
        score = published_accuracy(load_dataset(published / f"{name}.tar.gz"))
        assert score.frames == len(load_dataset(published / f"{name}.tar.gz").split("test"))
        assert score.per_state()["Crossing"] > 0.95
        acc[name] = score.accuracy
    assert acc["Dset-1.5"] > 0.85 and acc["Dset-2.0"] > 0.8
    assert acc["Dset-1.0"] < min(acc["Dset-1.5"], acc["Dset-2.0"]) - 0.1
