"""Vertex colours baked from labelled photos (singleshot6d.data.bake) and the z-buffer they rely on."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from singleshot6d.data.bake import (BakeFrame, bake_vertex_colors, fill_unseen, frames_from_records, has_colors,
                                    record_poses, sample_bilinear, visible_vertices)
from singleshot6d.data.meshes import builtin_mesh
from singleshot6d.data.render import RenderMesh, render
from singleshot6d.data.linemod import scaled_camera
from singleshot6d.data.poses import look_at_rotation
from singleshot6d.geometry import Mesh
from singleshot6d.core.raster import render_depth, render_mask

SIZE = (320, 240)
K = scaled_camera(SIZE)


def _sphere(subdivisions: int = 3, radius: float = 0.05) -> Mesh:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    v = np.asarray(m.vertices)
    colours = np.clip(128 + 110 * np.sin(v / radius * np.array([2.0, 3.0, 1.5]) + [0.3, 1.0, 2.0]), 0, 255)
    return Mesh(v, np.asarray(m.faces), colors=colours.astype(np.uint8))


def _views(mesh: Mesh, distance: float, n: int = 6) -> list[BakeFrame]:
    """Unshaded renders (ambient 1: every face shows its vertices' mean colour) around the object."""
    rm = RenderMesh.from_mesh(mesh)
    frames = []
    for k in range(n):
        R = look_at_rotation(2 * np.pi * k / n, np.deg2rad([-30, 20, 60][k % 3]), 0.3 * k)
        t = np.array([0.01 * (k % 2), -0.01, distance])
        r = render([rm], [(R, t)], K, SIZE, ambient=1.0)
        frames.append(BakeFrame(r.rgb, K, R, t, r.visible_mask(0)))
    return frames


def test_render_depth_matches_the_sphere_and_the_silhouette():
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    t = np.array([0.01, -0.02, 0.5])
    depth = render_depth(v, f, K, np.eye(3), t, SIZE)
    mask = render_mask(v, f, K, np.eye(3), t, SIZE)
    assert np.array_equal(np.isfinite(depth), mask) and mask.sum() > 1000
    ys, xs = np.nonzero(mask)
    rays = (np.linalg.inv(K) @ np.stack([xs, ys, np.ones_like(xs)])).T
    a, b, c = (rays**2).sum(1), -2 * rays @ t, t @ t - 0.05**2
    disc = b * b - 4 * a * c
    hit = disc >= 0
    z = (-b[hit] - np.sqrt(disc[hit])) / (2 * a[hit]) * rays[hit, 2]  # the near intersection
    err = np.abs(depth[ys[hit], xs[hit]] - z)
    assert hit.mean() > 0.97 and np.median(err) < 2e-4 and err.max() < 2e-3  # the polyhedron is inside the sphere


def test_render_depth_keeps_the_nearer_of_two_overlapping_faces():
    pts = np.array([[10, 10], [60, 10], [10, 60], [5, 5], [70, 5], [5, 70]], dtype=float)
    inverse = np.array([1 / 2.0] * 3 + [1 / 1.0] * 3)  # the second triangle at 1 m, in front
    from singleshot6d.core.raster import rasterize_depth

    depth = rasterize_depth(pts, inverse, np.array([[0, 1, 2], [3, 4, 5]]), (80, 80))
    assert depth[20, 20] == pytest.approx(1.0) and depth[66, 6] == pytest.approx(1.0)
    assert np.isinf(depth[79, 79]) and np.isinf(depth[0, 0])


def test_visible_vertices_are_the_near_side_and_in_the_mask():
    mesh = _sphere()
    t = np.array([0.0, 0.0, 0.4])
    visible, uv = visible_vertices(mesh.vertices, mesh.faces, K, np.eye(3), t, SIZE)
    z = mesh.vertices[:, 2] / 0.05  # the camera looks along +z: the near side has z < 0
    assert visible[z < -0.6].all() and not visible[z > -0.05].any()  # |cos| >= 0.2 from z < -0.45 on
    half = np.zeros((SIZE[1], SIZE[0]), dtype=bool)
    half[:, : int(K[0, 2])] = True
    in_half, _ = visible_vertices(mesh.vertices, mesh.faces, K, np.eye(3), t, SIZE, mask=half)
    assert in_half.sum() > 0 and not in_half[uv[:, 0] > K[0, 2] + 1].any() and (in_half <= visible).all()


def test_baked_colours_of_renders_recover_the_true_vertex_colours():
    mesh = _sphere()
    baked = bake_vertex_colors(mesh.vertices, mesh.faces, _views(mesh, 0.35))
    seen = baked.views > 0
    assert baked.seen_fraction > 0.95
    err = np.abs(baked.colors.astype(float) - mesh.colors.astype(float))[seen]
    assert np.median(err) < 4 and np.percentile(err, 95) < 15
    scrambled = np.abs(baked.colors.astype(float) - np.roll(mesh.colors, 100, axis=0).astype(float))[seen]
    assert np.median(scrambled) > 5 * np.median(err)  # the comparison can fail


def test_baked_colours_of_a_built_in_object_with_self_occlusion():
    mesh = builtin_mesh("duck")
    frames = _views(mesh, 0.3, n=9)
    baked = bake_vertex_colors(mesh.vertices, mesh.faces, frames)
    seen = baked.views > 0
    err = np.abs(baked.colors.astype(float) - mesh.colors.astype(float))[seen].max(axis=1)
    assert seen.mean() > 0.5 and np.median(err) < 8 and np.mean(err < 40) > 0.85
    # a vertex hidden inside the body (the head's part under the body's surface) is never "seen"
    assert not seen.all()


def test_without_masks_and_with_the_object_off_the_image():
    mesh = _sphere(2)
    frames = [BakeFrame(f.image, f.K, f.R, f.t) for f in _views(mesh, 0.35, n=3)]
    far = BakeFrame(frames[0].image, K, np.eye(3), np.array([5.0, 0.0, 0.5]))  # projects off the image
    baked = bake_vertex_colors(mesh.vertices, mesh.faces, frames + [far])
    assert baked.views.max() <= 3 and baked.seen_fraction > 0.5
    with pytest.raises(ValueError, match="no vertex is visible"):
        bake_vertex_colors(mesh.vertices, mesh.faces, [far])


def test_fill_unseen_copies_the_nearest_seen_colour():
    v = np.array([[0, 0, 0], [1, 0, 0], [0.9, 0, 0], [0.1, 0, 0]], dtype=float)
    c = np.array([[10, 10, 10], [200, 0, 0], [0, 0, 0], [0, 0, 0]], dtype=np.uint8)
    out = fill_unseen(v, c, np.array([True, True, False, False]))
    assert out[2].tolist() == [200, 0, 0] and out[3].tolist() == [10, 10, 10]


def test_sample_bilinear_is_exact_on_a_linear_image():
    yy, xx = np.mgrid[0:20, 0:30].astype(float)
    image = np.stack([xx, yy, xx + 2 * yy], axis=-1)
    uv = np.array([[3.25, 4.5], [0.0, 0.0], [29.0, 19.0], [12.7, 7.1]])
    out = sample_bilinear(image, uv)
    np.testing.assert_allclose(out, np.stack([uv[:, 0], uv[:, 1], uv[:, 0] + 2 * uv[:, 1]], axis=1), atol=1e-12)
    np.testing.assert_allclose(sample_bilinear(image, [[-5.0, 100.0]]), [[0.0, 19.0, 38.0]])  # clamped


def test_has_colors():
    box = trimesh.creation.box()
    assert not has_colors(box)  # trimesh's grey default
    assert not has_colors(None) and not has_colors(Mesh(np.zeros((3, 3)), np.zeros((1, 3), int)))
    assert not has_colors(np.full((5, 3), 255, dtype=np.uint8))
    box.visual.vertex_colors = np.tile([200, 10, 10, 255], (len(box.vertices), 1))
    assert not has_colors(box)  # one value for all
    box.visual.vertex_colors[0] = [0, 0, 0, 255]
    assert has_colors(box) and has_colors(builtin_mesh("bracket"))


def test_frames_from_records_read_the_photos_and_poses(duck_dataset):
    from singleshot6d.data.linemod import read_linemod

    root, K_set = duck_dataset
    records = read_linemod(root / "linemod", "duck", "train", K=K_set)
    poses = record_poses(records)
    assert all(p is not None for p in poses)
    frames = list(frames_from_records(records, max_frames=2))
    assert len(frames) == 2 and frames[0].mask is not None and frames[0].image.shape == (120, 160, 3)
    assert frames[0].mask.any()
    mesh = builtin_mesh("duck")
    visible, _ = visible_vertices(mesh.vertices, mesh.faces, frames[0].K, frames[0].R, frames[0].t, (160, 120),
                                  frames[0].mask)
    assert visible.sum() > 20
