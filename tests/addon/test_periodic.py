"""Periodic goal paths: drivers that play back exactly and survive save/load."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from coupled_spine_addon.solving import periodic  # noqa: E402


@pytest.fixture
def registered():
    import coupled_spine_addon

    owned = not hasattr(bpy.types.Object, "coupled_spine_path")
    if owned:
        coupled_spine_addon.register()
    bpy.ops.wm.read_homefile(use_empty=True)
    yield
    bpy.ops.wm.read_homefile(use_empty=True)
    if owned:
        coupled_spine_addon.unregister()


def _goal(name="Goal", location=(0.2, -0.1, 1.1)):
    obj = bpy.data.objects.new(name, None)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    return obj


def _positions(obj, frames):
    scene = bpy.context.scene
    out = []
    for f in frames:
        whole = int(np.floor(f))
        scene.frame_set(whole, subframe=float(f - whole))
        out.append(np.array(obj.matrix_world.translation))
    return np.array(out)


@pytest.mark.parametrize("shape", ["FIGURE_EIGHT", "CIRCLE"])
@pytest.mark.parametrize("plane", ["XZ", "YZ", "XY"])
def test_drivers_play_back_the_path_exactly(registered, shape, plane):
    obj = _goal()
    centre = np.array(obj.location)
    assert bpy.ops.coupled_spine.add_periodic_path(
        shape=shape, plane=plane, size=0.4, period=30.0, phase=3.0) == {"FINISHED"}
    frames = np.array([1.0, 3.0, 7.25, 10.5, 18.0, 33.0, 64.75, 100.0])
    got = _positions(obj, frames)
    want = centre + periodic.path_offsets(shape, plane, 0.4, 30.0, 3.0, frames)
    np.testing.assert_allclose(got, want, atol=2e-6)
    # The path moves in its plane only, over its full size.
    still = {"XZ": 1, "YZ": 0, "XY": 2}[plane]
    dense = _positions(obj, np.arange(3.0, 33.0, 0.5))
    np.testing.assert_allclose(dense[:, still], centre[still], atol=1e-6)
    first = {"XZ": 0, "YZ": 1, "XY": 0}[plane]
    assert np.ptp(dense[:, first]) == pytest.approx(0.4, abs=2e-3)
    for fcurve in obj.animation_data.drivers:
        assert fcurve.driver.is_valid and fcurve.driver.is_simple_expression


def test_path_is_periodic_and_figure_eight_crosses_centre(registered):
    obj = _goal()
    bpy.ops.coupled_spine.add_periodic_path(shape="FIGURE_EIGHT", plane="XZ", size=0.3,
                                            period=24.0, phase=1.0)
    a = _positions(obj, np.arange(1.0, 25.0))
    b = _positions(obj, np.arange(1.0, 25.0) + 5 * 24.0)
    np.testing.assert_allclose(a, b, atol=1e-5)
    np.testing.assert_allclose(a[0], obj.location, atol=1e-6)  # starts at the crossing
    np.testing.assert_allclose(a[12], obj.location, atol=1e-6)  # and crosses it mid-cycle
    assert np.linalg.norm(a[6] - a[18]) == pytest.approx(0.3, abs=1e-5)  # lobe tips


def test_survives_save_and_load(registered, tmp_path):
    obj = _goal()
    bpy.ops.coupled_spine.add_periodic_path(shape="CIRCLE", plane="YZ", size=0.5, period=40.0)
    frames = np.array([1.0, 11.0, 21.5, 37.0])
    before = _positions(obj, frames)
    path = str(tmp_path / "path.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    assert "Goal" not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["Goal"]
    np.testing.assert_allclose(_positions(obj, frames), before, atol=1e-7)
    settings = obj.coupled_spine_path
    assert (settings.enabled, settings.shape, settings.plane) == (True, "CIRCLE", "YZ")
    assert settings.period == 40.0


def test_editing_settings_rebuilds_and_remove_clears(registered):
    obj = _goal(location=(0.0, 0.0, 0.0))
    bpy.ops.coupled_spine.add_periodic_path(shape="CIRCLE", plane="XY", size=0.2, period=20.0,
                                            phase=0.0)
    np.testing.assert_allclose(_positions(obj, [0.0])[0], [0.1, 0.0, 0.0], atol=1e-6)
    obj.coupled_spine_path.size = 1.0
    np.testing.assert_allclose(_positions(obj, [0.0])[0], [0.5, 0.0, 0.0], atol=1e-6)
    obj.coupled_spine_path.plane = "XZ"
    np.testing.assert_allclose(_positions(obj, [5.0])[0], [0.0, 0.0, 0.5], atol=1e-6)
    assert len(obj.animation_data.drivers) == 2
    assert bpy.ops.coupled_spine.remove_periodic_path() == {"FINISHED"}
    assert len(obj.animation_data.drivers) == 0
    np.testing.assert_allclose(_positions(obj, [0.0, 5.0]), 0.0, atol=1e-9)


def test_set_centre_and_several_goals(registered):
    a = _goal("A")
    b = _goal("B")
    a.select_set(True)
    bpy.ops.coupled_spine.add_periodic_path(shape="FIGURE_EIGHT", plane="XZ", size=0.2,
                                            period=10.0, use_centre=True, centre=(1.0, 2.0, 3.0))
    for obj in (a, b):
        np.testing.assert_allclose(_positions(obj, [1.0])[0], [1.0, 2.0, 3.0], atol=1e-6)
    a.coupled_spine_path.period = 15.0
    assert periodic.common_period([a, b]) == 30.0
    assert periodic.common_period([]) is None


def test_bad_parameters():
    with pytest.raises(ValueError):
        periodic.path_expressions("FIGURE_EIGHT", "XZ", 1.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        periodic.path_offsets("SQUARE", "XZ", 1.0, 10.0, 0.0, [0.0])
