"""Shapes no model contains (symfactor_core.perturb): what the asymmetry-bias tests and bench rely on."""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.errors import MeshInputError
from symfactor_core.geometry import face_normals, vertex_normals
from symfactor_core.perturb import area_weights, normal_bump_field, occipital_flattening


@pytest.mark.parametrize("rms", [2.0, 5.0, 10.0])
def test_bump_field_has_the_asked_rms_folds_nothing_and_is_a_change_of_shape(head, template, rms):
    field = normal_bump_field(template, head.faces, rms, rng=3)
    w = area_weights(template, head.faces)
    assert np.sqrt(np.sum(w * np.sum(field**2, axis=1))) == pytest.approx(rms, rel=1e-9)
    # no triangle turns by more than 60 degrees (nothing folds over)
    n0, n1 = face_normals(template, head.faces), face_normals(template + field, head.faces)
    assert np.min(np.sum(n0 * n1, axis=1)) >= 0.5
    # along the normal: the tangential part (what geometry cannot see) is under 12 % of the
    # field's RMS (measured 9-10 % at every level on seeds 0-3)
    n = vertex_normals(template, head.faces)
    normal = np.sum(field * n, axis=1)
    tang = np.linalg.norm(field - normal[:, None] * n, axis=1)
    assert np.sqrt(np.sum(w * tang**2)) < 0.12 * rms
    # it is asymmetric: not a symmetric field
    a = head.topology.asymmetric_part(field)
    assert np.sum(a**2) > 0.01 * np.sum(field**2)
    # inputs are not changed, and the same seed gives the same field
    before = template.copy()
    np.testing.assert_array_equal(field, normal_bump_field(template, head.faces, rms, rng=3))
    np.testing.assert_array_equal(template, before)


def _creased(v, faces) -> float:
    """Share of triangles turned by more than 26 degrees from one of their corners' normals."""
    vn, fn = vertex_normals(v, faces), face_normals(v, faces)
    return float(np.mean(np.min([np.sum(fn * vn[faces[:, k]], axis=1) for k in range(3)], axis=0) < 0.9))


@pytest.mark.parametrize("rms", [2.0, 5.0, 10.0])
def test_bump_field_is_smooth_at_the_scale_of_the_triangles(head, template, rms):
    # The field is a smooth change of shape: it creases hardly more triangles than the head has
    # (the template: 5.0 %; with the field 4.8-5.6 % on seeds 3-5 at every level). Damping the
    # folded vertices one by one, as before 2026-12-18, creased 9-19 / 23-34 / 43-73 % of the
    # template's triangles at 2 / 5 / 10 mm: vertex-wide dents that no smooth morph can follow.
    base = _creased(template, head.faces)
    for seed in (3, 4, 5):
        field = normal_bump_field(template, head.faces, rms, rng=seed)
        assert _creased(template + field, head.faces) <= base + 0.015, seed


def test_bump_field_refuses_a_size_that_folds_the_head(head, template):
    # 30 mm RMS of bumps folds the template whatever the smooth damping does (seed 1: 7189
    # triangles turned by more than 60 degrees after every damping): refused, not returned folded
    with pytest.raises(MeshInputError, match="folds this head"):
        normal_bump_field(template, head.faces, 30.0, rng=1)


def test_bump_field_refuses_a_negative_size(head, template):
    with pytest.raises(MeshInputError, match="rms_mm"):
        normal_bump_field(template, head.faces, -1.0)


def test_occipital_flattening_is_one_sided_inward_and_as_deep_as_asked(head, template):
    flat = occipital_flattening(template, head.faces, depth_mm=10.0, side="right")
    depth = np.linalg.norm(flat, axis=1)
    assert depth.max() == pytest.approx(10.0, rel=1e-9)
    # only on the right (x < 0), at the back (z below the middle)
    moved = depth > 0
    assert np.all(template[moved, 0] < 0)
    assert np.all(template[moved, 2] < np.median(template[:, 2]))
    # inwards: the moved vertices lie below the unflattened surface, measured to its closest
    # point and the normal of that triangle (not the vertex normals the push uses); as deep as
    # the push where it is deep
    from symfactor_core.correspondence.surface import SurfaceQuery

    deep = depth > 5.0
    pts = (template + flat)[deep]
    cp, _, face = SurfaceQuery(template, head.faces).closest(pts)
    below = -np.sum((pts - cp) * face_normals(template, head.faces)[face], axis=1)
    assert np.all(below > 0.8 * depth[deep]), np.min(below / depth[deep])
    left = occipital_flattening(template, head.faces, 10.0, side="left")
    # the other side is its mirror image: the same depths exactly, the directions up to the
    # template's triangulation, which is not exactly mirror-symmetric (0.15 mm at 10 mm)
    np.testing.assert_allclose(np.linalg.norm(left, axis=1)[head.topology.mirror], depth, atol=1e-9)
    np.testing.assert_allclose(head.topology.reflect(left), flat, atol=0.2)
    with pytest.raises(MeshInputError, match="side"):
        occipital_flattening(template, head.faces, side="back")
