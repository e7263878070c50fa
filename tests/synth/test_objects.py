"""The object library: enough distinct, detailed, seeded objects; user meshes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from scanalign.errors import InputError
from scanalign.synth.families import FAMILIES
from scanalign.synth.objects import (
    LIBRARY,
    OBJECT_RADIUS,
    build_mesh,
    find_object,
    library_objects,
    user_objects,
)

ALL = LIBRARY["train"] + LIBRARY["test"]


def test_library_has_disjoint_splits_of_many_families():
    train, test = library_objects("train"), library_objects("test")
    assert len(train) >= 22 and len(test) >= 8
    assert not {s.name for s in train} & {s.name for s in test}
    assert len({s.family for s in ALL}) >= 7
    assert {s.family for s in test} <= {s.family for s in train}


def test_extra_train_objects_leave_the_standard_ones_and_the_test_split_alone():
    standard, test = library_objects("train"), library_objects("test")
    extended = library_objects("train", 2)
    assert extended[:len(standard)] == standard
    extra = extended[len(standard):]
    assert len(extra) == 2 * len({s.family for s in ALL})
    names = {s.name for s in extended}
    assert len(names) == len(extended) and not names & {s.name for s in test}
    assert not {s.seed for s in extra} & {s.seed for s in ALL}
    assert library_objects("test", 2) == test
    for spec in extra[::3]:
        vertices, faces = build_mesh(spec)
        assert len(faces) >= 15_000
        assert np.isclose(np.linalg.norm(vertices, axis=1).max(), OBJECT_RADIUS)
    assert find_object(extra[0].name) == extra[0]  # as a dataset.json names them
    with pytest.raises(InputError, match="extra objects"):
        library_objects("train", -1)


@pytest.mark.parametrize("spec", ALL, ids=lambda s: s.name)
def test_meshes_are_detailed_normalised_and_not_round(spec):
    vertices, faces = build_mesh(spec)
    assert 15_000 <= len(faces) <= 70_000
    assert np.isclose(np.linalg.norm(vertices, axis=1).max(), OBJECT_RADIUS)
    extent = np.linalg.svd(vertices - vertices.mean(0), compute_uv=False)
    assert extent[0] / extent[2] > 1.2  # principal spreads differ: not a ball


def test_same_seed_same_mesh_and_objects_differ():
    spec = find_object("knot-01")
    v1, _ = FAMILIES["knot"](np.random.default_rng(spec.seed))
    v2, _ = FAMILIES["knot"](np.random.default_rng(spec.seed))
    np.testing.assert_array_equal(v1, v2)
    a, b = build_mesh(find_object("rock-00")), build_mesh(find_object("rock-01"))
    assert not np.allclose(a[0], b[0])


def test_user_meshes_load_and_bad_ones_are_named(tmp_path):
    trimesh.creation.box((1.0, 2.0, 3.0)).export(tmp_path / "box.ply")
    specs = user_objects(tmp_path)
    assert [s.name for s in specs] == ["user-box"]
    vertices, _ = build_mesh(specs[0])
    assert np.isclose(np.linalg.norm(vertices, axis=1).max(), OBJECT_RADIUS)
    (tmp_path / "broken.obj").write_text("this is not a mesh\n")
    with pytest.raises(InputError, match="broken.obj"):
        user_objects(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no mesh file"):
        user_objects(empty)


def test_unknown_object_is_an_input_error():
    with pytest.raises(InputError, match="unknown object"):
        find_object("teapot")
