"""Circuits: the default one has every state and closes; bad descriptions name the piece and field."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tinydrive.errors import TrackError
from tinydrive.sim.track import BLACK, FLOOR, WHITE, build_circuit, default_circuit, load_circuit, stripe_intervals
from tinydrive.states import STATES

SQUARE = {
    "name": "square",
    "start": {"x_m": 0, "y_m": 0, "heading_deg": 0},
    "pieces": [
        {"type": "straight", "length_m": 1.0},
        {"type": "left_arc", "radius_m": 0.6, "angle_deg": 90},
        {"type": "straight", "length_m": 1.0},
        {"type": "left_arc", "radius_m": 0.6, "angle_deg": 90},
        {"type": "straight", "length_m": 1.0},
        {"type": "left_arc", "radius_m": 0.6, "angle_deg": 90},
        {"type": "straight", "length_m": 1.0},
        {"type": "left_arc", "radius_m": 0.6, "angle_deg": 90},
    ],
}


def _with(piece_index: int, **fields) -> dict:
    d = json.loads(json.dumps(SQUARE))
    d["pieces"][piece_index].update(fields)
    return d


def test_default_circuit_closes_and_contains_every_state():
    c = default_circuit()
    assert {p.state for p in c.pieces} == set(STATES)
    end = c.pieces[-1].end
    assert math.hypot(end.x_m - c.pieces[0].start.x_m, end.y_m - c.pieces[0].start.y_m) < 1e-6
    assert c.overlaps() == []


def test_floor_map_has_white_track_black_edges_and_grey_floor():
    c = default_circuit()
    p = c.pieces[1]  # a straight heading east
    mid = p.pose_at(p.length_m / 2)
    lateral = np.linspace(-0.5, 0.5, 201)
    x = mid.x_m - lateral * math.sin(mid.heading_rad)
    y = mid.y_m + lateral * math.cos(mid.heading_rad)
    m = c.material_at(x, y)
    assert m[100] == WHITE
    assert m[0] == FLOOR and m[-1] == FLOOR
    # a 2.54 cm black edge line on each side at +-30.5 cm
    edge = np.abs(np.abs(lateral) - (c.track_width_m / 2 - c.line_width_m / 2)) < 0.008
    assert np.all(m[edge] == BLACK)


@pytest.mark.parametrize("ptype,count", [("start_speed_limit", 5), ("end_speed_limit", 3), ("finish_line", 2)])
def test_markings_are_centred_lengthwise_stripes(ptype, count):
    c = default_circuit()
    piece = next(p for p in c.pieces if p.type == ptype)
    mid = piece.pose_at(piece.length_m / 2)
    lateral = np.linspace(-0.26, 0.26, 521)  # inside the edge lines
    x = mid.x_m - lateral * math.sin(mid.heading_rad)
    y = mid.y_m + lateral * math.cos(mid.heading_rad)
    dark = c.material_at(x, y) == BLACK
    runs = np.count_nonzero(np.diff(dark.astype(int)) == 1) + int(dark[0])
    assert runs == count
    lo, hi = stripe_intervals(ptype)[0][0], stripe_intervals(ptype)[-1][1]
    assert abs(lo + hi) < 1e-9  # centred


def test_a_square_circuit_builds():
    c = build_circuit(SQUARE)
    assert c.length_m == pytest.approx(4.0 + 2 * math.pi * 0.6)


def test_unknown_piece_type_names_the_piece():
    with pytest.raises(TrackError, match=r"piece 2: unknown piece type 'hairpin'"):
        build_circuit(_with(2, type="hairpin"))


def test_out_of_range_radius_names_piece_and_field():
    with pytest.raises(TrackError, match=r"piece 1 \(left_arc\): field 'radius_m' = 0.2 is out of range"):
        build_circuit(_with(1, radius_m=0.2))


def test_negative_length_and_missing_field_are_errors():
    with pytest.raises(TrackError, match=r"piece 0 \(straight\): field 'length_m' = -1"):
        build_circuit(_with(0, length_m=-1))
    d = json.loads(json.dumps(SQUARE))
    del d["pieces"][3]["angle_deg"]
    with pytest.raises(TrackError, match=r"piece 3 \(left_arc\): missing field 'angle_deg'"):
        build_circuit(d)


def test_unknown_field_is_an_error():
    with pytest.raises(TrackError, match=r"piece 0 \(straight\): unknown field 'lenght_m'"):
        build_circuit(_with(0, lenght_m=1.0))


def test_a_gap_between_pieces_names_the_piece():
    d = _with(2, at={"x_m": 1.6, "y_m": 0.9, "heading_deg": 90})
    with pytest.raises(TrackError, match=r"piece 2 \(straight\): field 'at'.*gap of 0.3"):
        build_circuit(d)


def test_a_circuit_that_does_not_close_is_an_error():
    with pytest.raises(TrackError, match=r"does not close: piece 7 \(left_arc\)"):
        build_circuit(_with(0, length_m=1.3))


def test_overlapping_pieces_are_an_error():
    d = json.loads(json.dumps(SQUARE))
    d["pieces"] = d["pieces"] * 2  # closes after two laps, each piece on top of itself
    with pytest.raises(TrackError, match=r"overlaps piece"):
        build_circuit(d)


def test_circuit_files_yaml_and_json(tmp_path):
    import yaml

    (tmp_path / "c.yaml").write_text(yaml.safe_dump(SQUARE))
    (tmp_path / "c.json").write_text(json.dumps(SQUARE))
    assert load_circuit(tmp_path / "c.yaml").length_m == load_circuit(tmp_path / "c.json").length_m
    (tmp_path / "bad.yaml").write_text("pieces: [ {type: straight, length_m: 1.0\n")
    with pytest.raises(TrackError, match=r"bad.yaml: not valid YAML"):
        load_circuit(tmp_path / "bad.yaml")
    with pytest.raises(TrackError, match="circuit file not found"):
        load_circuit(tmp_path / "missing.yaml")
    bad = _with(1, radius_m="wide")
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(TrackError, match=r"bad.json: piece 1 \(left_arc\): field 'radius_m' = 'wide' is not"):
        load_circuit(tmp_path / "bad.json")
