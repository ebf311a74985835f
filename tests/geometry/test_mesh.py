import pytest
import torch
import trimesh

from mcrender.errors import MeshError
from mcrender.geometry.mesh import Mesh, TriangleSoup, load_mesh


def test_load_formats_roundtrip(tmp_path):
    m = trimesh.creation.icosphere(1)
    for ext in ("obj", "ply", "stl", "glb"):
        p = tmp_path / f"s.{ext}"
        m.export(p)
        mesh = load_mesh(p)
        assert mesh.num_faces == len(m.faces)
        assert torch.isfinite(mesh.vertices).all()
        assert abs(float(mesh.face_areas().sum()) - m.area) < 1e-4


def test_bad_files(tmp_path):
    with pytest.raises(MeshError, match="not found"):
        load_mesh(tmp_path / "missing.obj")
    bad = tmp_path / "bad.ply"
    bad.write_text("ply\nformat garbage\n")
    with pytest.raises(MeshError, match="bad.ply"):
        load_mesh(bad)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(MeshError, match="empty.obj"):
        load_mesh(empty)
    oor = tmp_path / "oor.obj"
    oor.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert load_mesh(oor).num_faces == 1


def test_validation_errors():
    v = torch.zeros(3, 3)
    with pytest.raises(MeshError, match="out of range"):
        Mesh(v, torch.tensor([[0, 1, 5]]))
    with pytest.raises(MeshError, match="NaN"):
        Mesh(torch.tensor([[0.0, 0, 0], [1, 0, float("nan")], [0, 1, 0]]), torch.tensor([[0, 1, 2]]))
    with pytest.raises(MeshError, match="empty"):
        Mesh(v, torch.zeros(0, 3, dtype=torch.long))


def test_soup_shape_ids_and_transform():
    a = Mesh(torch.eye(3), torch.tensor([[0, 1, 2]]))
    m = torch.eye(4)
    m[:3, 3] = torch.tensor([1.0, 2.0, 3.0])
    b = a.transformed(m)
    soup = TriangleSoup.from_meshes([a, b, b])
    assert soup.shape_id.tolist() == [0, 1, 2]
    assert torch.allclose(soup.v0[1], torch.tensor([2.0, 2.0, 3.0]))


def test_obj_vertex_normals_are_kept_and_face_normals_drop_them(tmp_path):
    p = tmp_path / "n.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvn 0 0 1\nvn 0 0.6 0.8\nf 1//1 2//2 3//3\n")
    m = load_mesh(p)
    assert m.normals is not None and torch.allclose(m.normals[2], torch.tensor([0.0, 0.6, 0.8]))
    assert load_mesh(p, face_normals=True).normals is None


def test_glb_scene_transforms_are_applied(tmp_path):
    box = trimesh.creation.box()
    scene = trimesh.Scene()
    scene.add_geometry(box, transform=trimesh.transformations.translation_matrix([5.0, 0, 0]))
    p = tmp_path / "s.glb"
    scene.export(p)
    m = load_mesh(p)
    assert abs(float(m.vertices[:, 0].mean()) - 5.0) < 1e-5


def test_obj_with_several_objects_and_groups_loads_every_triangle(tmp_path):
    p = tmp_path / "multi.obj"
    p.write_text("o first\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\ng second_group\nv 0 0 1\nv 1 0 1\nv 0 1 1\nv 1 1 1\n"
                 "f 4 5 6\nf 5 7 6\n")
    from mcrender.geometry.mesh import load_mesh
    m = load_mesh(p)
    assert m.num_faces == 3 and m.vertices.shape == (7, 3)
