import json

import cv2
import numpy as np
import pytest

from scanalign.errors import InputError
from scanalign.io.pairs import read_pair, write_pair
from scanalign.io.sequence import read_sequence
from scanalign.io.views import list_view_ids, read_view, write_view
from scanalign.scan import FlowField, PairScene
from tests.conftest import sphere_view


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_view_round_trip_is_byte_exact(tmp_path, sphere):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    write_view(a, 3, sphere)
    write_view(b, 3, read_view(a, 3))
    assert _files(a) == _files(b)


def test_view_round_trip_is_quantisation_exact(tmp_path, sphere):
    write_view(tmp_path, 0, sphere)
    back = read_view(tmp_path, 0)
    lo, hi = back.depth_range
    assert np.array_equal(back.mask, sphere.mask)
    assert np.abs(back.depth - sphere.depth).max() <= (hi - lo) / 65535 / 2 + 1e-6
    assert np.abs(back.normals - sphere.normals).max() <= 1 / 255 + 1e-6
    assert np.array_equal(back.image, sphere.image)
    assert np.allclose(back.K, sphere.K) and np.allclose(back.light_pos, sphere.light_pos)


def test_decoding_matches_hand_computed_values(tmp_path):
    depth = np.zeros((4, 5), np.uint16)
    depth[1, 2], depth[3, 4] = 65535, 1000
    normal_bgr = np.zeros((4, 5, 3), np.uint8)
    normal_bgr[1, 2] = (255, 127, 0)  # B, G, R as OpenCV stores them
    image = np.full((4, 5), 7, np.uint8)
    cv2.imwrite(str(tmp_path / "depth0.png"), depth)
    cv2.imwrite(str(tmp_path / "normal0.png"), normal_bgr)
    cv2.imwrite(str(tmp_path / "image0.png"), image)
    K = [[10, 0, 2], [0, 10, 1.5], [0, 0, 1]]
    (tmp_path / "data0.json").write_text(json.dumps({"K": K, "minDepth": 1.0, "maxDepth": 3.0}))
    view = read_view(tmp_path, 0)
    assert view.depth[1, 2] == pytest.approx(3.0)
    assert view.depth[3, 4] == pytest.approx(1000 * 2.0 / 65535 + 1.0, abs=1e-6)
    assert view.depth[0, 0] == 0 and view.mask.sum() == 2
    # R=0, G=127, B=255 -> n = (2*0/255 - 1, 2*127/255 - 1, 1 - 2*255/255) = (-1, -0.004, -1)
    assert np.allclose(view.normals[1, 2], [-1.0, 2 * 127 / 255 - 1, -1.0], atol=1e-6)
    # Normals are re-masked where depth has no data.
    assert not view.normals[3, 4].any() or view.mask[3, 4]


def test_flow_decoding_matches_hand_computed_values(tmp_path, sphere):
    write_view(tmp_path, 0, sphere)
    write_view(tmp_path, 1, sphere)
    meta = json.loads((tmp_path / "data0.json").read_text())
    meta.update(minFlowX=-10.0, maxFlowX=10.0, minFlowY=-5.0, maxFlowY=15.0)
    (tmp_path / "data0.json").write_text(json.dumps(meta))
    ys, xs = np.nonzero(sphere.mask)
    y, x = ys[0], xs[0]
    raw = np.zeros((*sphere.shape, 3), np.uint16)
    raw[y, x] = (0, 65535, 32768)  # B=0, G=flowY raw, R=flowX raw in OpenCV's order
    cv2.imwrite(str(tmp_path / "flow0.png"), raw)
    pair = read_pair(tmp_path)
    assert pair.flow01.valid.sum() == 1
    assert pair.flow01.flow[y, x, 0] == pytest.approx(32768 * 20 / 65535 - 10, abs=1e-5)
    assert pair.flow01.flow[y, x, 1] == pytest.approx(15.0, abs=1e-5)
    assert pair.flow10 is None


@pytest.mark.parametrize("lo, hi", [(5.0, -5.0), (3.0, 3.0)])
def test_an_empty_flow_range_is_refused(tmp_path, sphere, lo, hi):
    write_view(tmp_path, 0, sphere)
    meta = json.loads((tmp_path / "data0.json").read_text())
    meta.update(minFlowX=-10.0, maxFlowX=10.0, minFlowY=lo, maxFlowY=hi)
    (tmp_path / "data0.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match=rf"data0.json: minFlowY \({lo}\) must be below maxFlowY"):
        read_view(tmp_path, 0)


def test_pair_round_trip_is_byte_exact_and_keeps_flow(tmp_path, sphere):
    rng = np.random.default_rng(0)
    flow = rng.uniform(-20, 20, size=(*sphere.shape, 2)).astype(np.float32)
    valid = sphere.mask & (rng.random(sphere.shape) > 0.2)
    field = FlowField(flow, valid)
    pair = PairScene(sphere, sphere_view(seed=1), field, field, field, field)
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    write_pair(a, pair)
    back = read_pair(a)
    assert np.array_equal(back.flow01.valid, valid)
    lox, hix, _, _ = back.flow01.value_range
    assert np.abs(back.flow01.flow[valid] - flow[valid]).max() <= (hix - lox) / 65535
    write_pair(b, back)
    assert _files(a) == _files(b)


def test_views_are_ordered_by_number_not_text(tmp_path, sphere):
    for k in (10, 9, 2):
        write_view(tmp_path, k, sphere)
    assert list_view_ids(tmp_path) == [2, 9, 10]
    sequence = read_sequence(tmp_path)
    assert sequence.view_ids == [2, 9, 10]
    # Messages number views by position: the reader says so, naming the files.
    assert len(sequence.notes) == 1
    assert "view 0 is depth2.png, view 1 is depth9.png, view 2 is depth10.png" in sequence.notes[0]


def test_views_numbered_from_0_without_a_gap_need_no_note(tmp_path, sphere):
    for k in (0, 1, 2):
        write_view(tmp_path, k, sphere)
    assert read_sequence(tmp_path).notes == ()


def test_writer_leaves_no_temporary_files(tmp_path, sphere):
    write_view(tmp_path, 0, sphere)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "data0.json", "depth0.png", "image0.png", "normal0.png"]


def test_colour_image_is_converted_to_gray(tmp_path, sphere):
    write_view(tmp_path, 0, sphere)
    rgb = np.zeros((*sphere.shape, 3), np.uint8)
    rgb[..., 2] = 200  # pure red in OpenCV's B, G, R order
    cv2.imwrite(str(tmp_path / "image0.png"), rgb)
    gray = read_view(tmp_path, 0).image
    assert gray.ndim == 2 and abs(int(gray[0, 0]) - round(0.299 * 200)) <= 1


def test_missing_depth_names_the_file(tmp_path, sphere):
    write_view(tmp_path, 0, sphere)
    (tmp_path / "depth0.png").unlink()
    with pytest.raises(InputError, match="depth0.png: file is missing"):
        read_view(tmp_path, 0)
