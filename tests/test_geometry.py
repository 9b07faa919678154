"""The one mesh-array check, normals and rigid fits (symfactor_core.geometry, .progress)."""

import numpy as np
import pytest

from symfactor_core.errors import Cancelled, MeshInputError
from symfactor_core.geometry import (
    apply_similarity,
    check_faces,
    check_mesh,
    check_vertices,
    rotations_from_covariances,
    similarity_fit,
    vertex_normals,
)
from symfactor_core.progress import check_cancel, fraction_progress, report, sub_progress


def _rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_whole_number_float_faces_are_accepted_and_converted():
    f = check_faces(np.array([[0.0, 1.0, 2.0]]), 3)
    assert f.dtype == np.int64 and f.tolist() == [[0, 1, 2]]


@pytest.mark.parametrize("faces, text", [
    (np.array([[0.5, 1, 2]]), "whole numbers"),
    (np.array([[0, 1, 3]]), "vertex 3, outside 0..2"),
    (np.array([[-1, 1, 2]]), "vertex -1"),
    (np.array([[0, 1, 2, 0]]), "split quads"),
    (np.zeros((0, 3), int), "no faces"),
    (None, "no faces"),
])
def test_bad_faces_are_refused_with_a_message(faces, text):
    with pytest.raises(MeshInputError, match=text):
        check_faces(faces, 3, what="scan")


def test_empty_faces_allowed_for_point_clouds():
    assert check_faces(None, 3, allow_empty=True).shape == (0, 3)


@pytest.mark.parametrize("v, text", [
    (np.zeros((0, 3)), "no vertices"),
    (np.zeros((3, 2)), r"\(N, 3\)"),
    (np.array([[0, 0, np.nan]] * 3), "non-finite"),
    (np.array([["a", "b", "c"]]), "numbers"),
])
def test_bad_vertices_are_refused(v, text):
    with pytest.raises(MeshInputError, match=text):
        check_vertices(v)


def test_check_mesh_does_not_hand_back_the_callers_faces():
    f = np.array([[0, 1, 2]])
    _, g = check_mesh(np.eye(3), f)
    g[0, 0] = 2
    assert f[0, 0] == 0


def test_vertex_normals_of_a_sphere_point_outwards():
    import trimesh
    s = trimesh.creation.icosphere(3)
    n = vertex_normals(s.vertices, s.faces)
    radial = s.vertices / np.linalg.norm(s.vertices, axis=1, keepdims=True)
    assert np.min(np.sum(n * radial, axis=1)) > 0.999
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)


def test_similarity_fit_recovers_a_known_transform():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(30, 3)) * 50
    r, s, t = _rotation(rng), 1.3, np.array([5.0, -2.0, 8.0])
    b = apply_similarity(a, s, r, t)
    s2, r2, t2 = similarity_fit(a, b)
    assert abs(s2 - s) < 1e-12 and np.allclose(r2, r, atol=1e-12) and np.allclose(t2, t, atol=1e-9)
    s3, r3, _ = similarity_fit(a, apply_similarity(a, 1.0, r, t), scale=False)
    assert s3 == 1.0 and np.allclose(r3, r, atol=1e-12)


def test_batched_kabsch_gives_proper_rotations_even_for_reflections():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(4, 20, 3))
    b = a * np.array([-1.0, 1, 1])  # mirror images: the best proper rotation is not the reflection
    rot, _ = rotations_from_covariances(np.swapaxes(a, 1, 2) @ b)
    assert np.allclose(np.linalg.det(rot), 1.0)


def test_progress_protocol():
    seen = []
    sub = sub_progress(lambda d, n, t="": seen.append((d, n, t)), 10, 20, 100, "stage")
    sub(1, 2)
    report(sub, 5, 2)  # clipped to 2 of 2
    fraction_progress(lambda d, n, t="": seen.append((d, n, t)), 0.25, "morph")
    assert seen == [(15, 100, "stage"), (20, 100, "stage"), (250, 1000, "morph")]
    check_cancel(lambda: False)
    with pytest.raises(Cancelled, match="morphing was cancelled"):
        check_cancel(lambda: True, "morphing")
