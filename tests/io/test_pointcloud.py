"""The JSON outputs keep 10 significant digits: runs that differ by Open3D's summation
order (about 1e-15) write the same bytes, and the poses read back as written; a file
Open3D leaves incomplete (a full disk) is refused."""

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from scanalign.errors import OutputError
from scanalign.geometry.transforms import axis_angle_to_matrix, make_transform
from scanalign.io.pointcloud import (
    check_ply_complete,
    read_poses,
    write_mesh,
    write_point_cloud,
    write_pose_graph,
    write_poses,
)


def _pose(noise: float) -> np.ndarray:
    T = make_transform(axis_angle_to_matrix(np.array([0.3, 1.0, 0.2]), 0.7), np.array([0.12, -0.5, 2.0]))
    return T + noise * np.eye(4)


def _graph(noise: float) -> o3d.pipelines.registration.PoseGraph:
    reg = o3d.pipelines.registration
    graph = reg.PoseGraph()
    graph.nodes.append(reg.PoseGraphNode(np.eye(4)))
    graph.nodes.append(reg.PoseGraphNode(_pose(noise)))
    graph.edges.append(reg.PoseGraphEdge(0, 1, _pose(noise), 1e4 * np.eye(6) + noise, False, 1.0))
    return graph


def test_poses_that_differ_by_rounding_noise_write_the_same_file(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    write_poses(a, 2, {0: np.eye(4), 1: _pose(0.0)}, [], "camera frame of view 0")
    write_poses(b, 2, {0: np.eye(4), 1: _pose(2e-15)}, [], "camera frame of view 0")
    assert a.read_bytes() == b.read_bytes()
    assert np.allclose(read_poses(a)[1], _pose(0.0), rtol=0, atol=1e-9)
    c = tmp_path / "c.json"
    write_poses(c, 2, {0: np.eye(4), 1: _pose(1e-6)}, [], "camera frame of view 0")
    assert c.read_bytes() != a.read_bytes()  # a real difference still shows


def test_pose_graphs_that_differ_by_rounding_noise_write_the_same_file(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    write_pose_graph(a, _graph(0.0))
    write_pose_graph(b, _graph(2e-15))
    assert a.read_bytes() == b.read_bytes()
    back = o3d.io.read_pose_graph(str(a))
    assert len(back.nodes) == 2 and len(back.edges) == 1
    assert np.allclose(back.nodes[1].pose, _pose(0.0), rtol=0, atol=1e-9)


def test_a_mesh_face_naming_a_missing_vertex_is_refused(tmp_path):
    import pytest
    import trimesh

    from scanalign.errors import InputError
    from scanalign.io.pointcloud import read_mesh

    path = tmp_path / "object.ply"
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False).export(path)
    vertices, faces = read_mesh(path)
    assert len(vertices) == 3 and faces.tolist() == [[0, 1, 2]]
    data = path.read_bytes()
    header_end = data.index(b"end_header\n") + len(b"end_header\n")
    body = bytearray(data[header_end:])
    body[-4:] = (7).to_bytes(4, "little")  # the face's last index: vertex 7 of 3
    path.write_bytes(data[:header_end] + bytes(body))
    with pytest.raises(InputError, match="object.ply: a face names vertex 7, the mesh has 3"):
        read_mesh(path)


class TestIncompleteWrites:
    """Open3D reports success when the disk fills halfway through a PLY: the size its
    header promises is checked before the file is renamed into place."""

    @staticmethod
    def _cloud():
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((500, 3))))
        cloud.estimate_normals()
        cloud.colors = o3d.utility.Vector3dVector(np.full((500, 3), 0.5))
        return cloud

    def test_complete_clouds_and_meshes_pass(self, tmp_path):
        write_point_cloud(tmp_path / "c.ply", self._cloud())
        check_ply_complete(tmp_path / "c.ply")
        mesh = o3d.geometry.TriangleMesh.create_sphere(resolution=8)
        write_mesh(tmp_path / "m.ply", mesh)
        check_ply_complete(tmp_path / "m.ply")
        assert len(o3d.io.read_triangle_mesh(str(tmp_path / "m.ply")).triangles) == len(mesh.triangles)

    @pytest.mark.parametrize("cut", [1, 700, 5000])
    @pytest.mark.parametrize("kind", ["cloud", "mesh"])
    def test_a_cut_short_ply_is_refused(self, tmp_path, cut, kind):
        if kind == "cloud":
            write_point_cloud(tmp_path / "c.ply", self._cloud())
        else:
            write_mesh(tmp_path / "c.ply", o3d.geometry.TriangleMesh.create_sphere(resolution=8))
        data = (tmp_path / "c.ply").read_bytes()
        (tmp_path / "cut.ply").write_bytes(data[:-cut])
        with pytest.raises(OSError, match="is the disk full"):
            check_ply_complete(tmp_path / "cut.ply")

    def test_a_write_that_open3d_cut_short_leaves_no_file(self, tmp_path, monkeypatch):
        real = o3d.t.io.write_point_cloud

        def fills_the_disk(path, cloud, **kwargs):
            ok = real(path, cloud, **kwargs)
            with open(path, "r+b") as f:
                f.truncate(f.seek(0, 2) // 2)
            return ok

        monkeypatch.setattr(o3d.t.io, "write_point_cloud", fills_the_disk)
        with pytest.raises(OutputError, match=r"c\.ply: could not be written: the PLY came out"):
            write_point_cloud(tmp_path / "c.ply", self._cloud())
        assert list(tmp_path.iterdir()) == []

    def test_a_pose_graph_cut_short_is_refused(self, tmp_path, monkeypatch):
        def writes_half(path, graph):
            Path(path).write_text('{"class_name" : "PoseGraph", "nodes" : [')

        monkeypatch.setattr(o3d.io, "write_pose_graph", writes_half)
        with pytest.raises(OutputError, match="incomplete pose graph"):
            write_pose_graph(tmp_path / "g.json", o3d.pipelines.registration.PoseGraph())
        assert list(tmp_path.iterdir()) == []
