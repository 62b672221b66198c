"""Glass stays transparent and lights emissive in what `materials assign` writes; the unary's sharp retrieval kernel."""

import numpy as np
import pygltflib
import trimesh

from vizcraft.geometry import Material, write_shape
from vizcraft.geometry.shape import Part, Shape
from vizcraft.materials.factor_graph import adaptive_weights
from vizcraft.materials.shading import GLASS_ALPHA, EmissiveMaterial, class_shading
from vizcraft.render.views import render_shape


def _box_shape(material: Material) -> Shape:
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    return Shape("box", [Part("box", np.asarray(box.vertices, float), np.asarray(box.faces, np.int64), 0, "box")],
                 [material])


def test_glass_and_light_classes_get_their_gltf_properties(tmp_path):
    glass = class_shading(Material.from_phong("Windows", kd=(0.3, 0.5, 0.6)))
    lamp = class_shading(Material.from_metallic_roughness("TrafficLight", (0.5, 0.1, 0.05, 1.0)))
    wood = Material.from_phong("DarkWood.005", kd=(0.3, 0.2, 0.1))
    assert class_shading(wood) == wood                              # other classes unchanged
    assert isinstance(lamp, EmissiveMaterial) and lamp.emissive == (1.0, 0.2, 0.1)
    for material, check in ((glass, "glass"), (lamp, "light")):
        path = tmp_path / f"{check}.glb"
        write_shape(_box_shape(material), path)
        written = pygltflib.GLTF2().load(str(path)).materials[0]
        if check == "glass":
            assert written.alphaMode == "BLEND"
            assert abs(written.pbrMetallicRoughness.baseColorFactor[3] - GLASS_ALPHA) < 1e-6
        else:
            assert written.alphaMode in (None, "OPAQUE")
            assert np.allclose(written.emissiveFactor, [1.0, 0.2, 0.1])
    # an already transparent glass keeps its own opacity
    thin = Material.from_metallic_roughness("Glass", (0.9, 0.9, 0.9, 0.1))
    assert class_shading(thin).display_color[3] == 0.1


def test_the_render_shows_glass_through_and_lights_lit():
    def render(material):
        return render_shape(_box_shape(material), width=96, height=96).astype(float)

    background = render(Material.from_phong("Paint", kd=(0.3, 0.5, 0.6), d=0.0))   # nothing drawn
    opaque = render(Material.from_phong("Paint", kd=(0.3, 0.5, 0.6)))
    glass = render(class_shading(Material.from_phong("Glass", kd=(0.3, 0.5, 0.6))))
    covered = np.abs(opaque - background).sum(-1) > 30
    assert covered.mean() > 0.05
    # through the glass: closer to what is behind it than the opaque box is
    assert np.abs(glass - background)[covered].mean() < 0.7 * np.abs(opaque - background)[covered].mean()
    dark = Material.from_phong("Plastic", kd=(0.1, 0.08, 0.02))
    lamp = class_shading(Material.from_phong("Lamp", kd=(0.1, 0.08, 0.02)))
    assert render(lamp)[covered].mean() > 2.0 * render(dark)[covered].mean()


def test_adaptive_kernel_copies_a_clear_match_and_averages_close_ones():
    d = np.array([[10.0, 30.0, 40.0],          # one clear match: nearly all the weight
                  [10.0, 10.5, 11.0],          # three about as near: shared
                  [0.0, 4.0, np.inf]])         # an exact repeat, the floor keeps the next one in; inf is out
    w = adaptive_weights(d, 0.5)
    assert np.allclose(w.sum(1), 1.0)
    assert w[0, 0] > 0.999
    assert w[1].min() > 0.2
    assert 0.0 < w[2, 1] < w[2, 0] and w[2, 2] == 0.0
