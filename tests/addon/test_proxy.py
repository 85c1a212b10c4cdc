"""The proxy body: one skinned prism per bone, following the pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from coupled_spine_addon.bridge import proxy  # noqa: E402


@pytest.fixture
def chain():
    bpy.ops.wm.read_homefile(use_empty=True)
    data = bpy.data.armatures.new("Rig")
    obj = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i in range(3):
        eb = data.edit_bones.new(f"b{i}")
        eb.head, eb.tail = (0.0, 0.0, 0.2 * i), (0.0, 0.0, 0.2 * (i + 1))
        eb.parent, eb.use_connect = parent, parent is not None
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.location = (1.0, 0.0, 0.0)
    yield obj
    bpy.ops.wm.read_homefile(use_empty=True)


def _world_verts(obj):
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    evaluated.to_mesh_clear()
    m = np.array(obj.matrix_world)
    co = co.reshape(-1, 3)
    return co @ m[:3, :3].T + m[:3, 3]


def test_proxy_follows_the_pose(chain):
    body = proxy.build_proxy(chain, sides=6, color=lambda b: (1.0, 0.5, 0.2, 1.0))
    assert proxy.find_proxy(chain) == body
    assert len(body.data.vertices) == 3 * 12 and len(body.data.polygons) == 3 * 8
    assert [g.name for g in body.vertex_groups] == ["b0", "b1", "b2"]
    assert len(body.data.materials) == 1
    rest = _world_verts(body)
    # At rest the prisms sit on the bones, in world space.
    np.testing.assert_allclose(rest[:, :2].mean(axis=0), [1.0, 0.0], atol=1e-6)
    assert rest[:, 2].min() == pytest.approx(0.0, abs=1e-6)
    assert rest[:, 2].max() == pytest.approx(0.6, abs=1e-6)

    pb = chain.pose.bones["b1"]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (math.pi / 2, 0.0, 0.0)
    bpy.context.view_layer.update()
    posed = _world_verts(body)
    np.testing.assert_allclose(posed[:12], rest[:12], atol=1e-6)  # b0 did not move
    moved = posed[12:]
    head = np.array(chain.matrix_world @ pb.head)
    tail = np.array(chain.matrix_world @ pb.tail)
    assert np.ptp(moved[:, 2]) < 0.1  # b1 now lies flat
    # Every vertex of b1's prism is within its radius of the posed bone's segment.
    axis = (tail - head) / np.linalg.norm(tail - head)
    radial = (moved - head) - np.outer((moved - head) @ axis, axis)
    assert np.all(np.linalg.norm(radial, axis=1) <= 0.06 + 1e-6)


def test_rebuild_replaces_and_remove(chain):
    first = proxy.build_proxy(chain)
    name = first.name
    second = proxy.build_proxy(chain)
    assert len([o for o in bpy.data.objects if o.get(proxy.PROXY_TAG)]) == 1
    assert second.name == name
    proxy.remove_proxy(chain)
    assert proxy.find_proxy(chain) is None
    assert len(bpy.data.meshes) == 0


def test_rejects_non_armature(chain):
    empty = bpy.data.objects.new("E", None)
    with pytest.raises(TypeError):
        proxy.build_proxy(empty)
