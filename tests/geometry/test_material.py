
import numpy as np
import pytest

from vizcraft.geometry import Material, load_shape, write_shape
from vizcraft.geometry.material import (
    metallic_roughness_from_specular_glossiness,
    parse_mtl,
    roughness_from_shininess,
    shininess_from_roughness,
)
from vizcraft.geometry.io import read_gltf_json

from tests.helpers import box_part, make_shape


def test_shininess_roughness_inverse():
    for ns in (0.0, 1.0, 10.0, 96.0, 500.0, 1000.0):
        assert shininess_from_roughness(roughness_from_shininess(ns)) == pytest.approx(ns, rel=1e-6, abs=1e-6)
    assert shininess_from_roughness(1.0) == pytest.approx(0.0)
    assert shininess_from_roughness(0.0) == 1000.0  # clamped


def test_specular_glossiness_dielectric_and_metal():
    base, metallic, rough = metallic_roughness_from_specular_glossiness((0.5, 0.2, 0.1), (0.04,) * 3, 0.7)
    assert metallic == pytest.approx(0.0, abs=1e-6)
    assert np.allclose(base, np.array([0.5, 0.2, 0.1]) * 0.96 / 0.96, atol=1e-6)
    assert rough == pytest.approx(0.3)
    base, metallic, _ = metallic_roughness_from_specular_glossiness((0, 0, 0), (0.9, 0.6, 0.2), 1.0)
    assert metallic == pytest.approx(1.0, abs=1e-3)
    assert np.allclose(base, (0.9, 0.6, 0.2), atol=1e-2)


def test_metallic_roughness_to_phong_views():
    m = Material.from_metallic_roughness("gold", (1.0, 0.8, 0.3, 1.0), metallic=1.0, roughness=0.3)
    assert m.kd == pytest.approx((0, 0, 0))
    assert m.ks == pytest.approx((1.0, 0.8, 0.3))
    plastic = Material.from_metallic_roughness("red", (0.8, 0.1, 0.1, 1.0), metallic=0.0, roughness=1.0)
    assert plastic.kd == pytest.approx((0.8, 0.1, 0.1))
    assert plastic.ks == pytest.approx((0.04,) * 3)
    glass = Material.from_metallic_roughness("glass", (1, 1, 1, 1), 0.0, 0.05, transmission=1.0)
    assert glass.d == pytest.approx(0.0)


def test_phong_round_trips_through_gltf_with_khr_materials_specular():
    m = Material.from_phong("steel", kd=(0.1, 0.12, 0.15), ks=(0.7, 0.7, 0.72), ns=180.0, d=0.9)
    doc = m.to_gltf()
    assert "KHR_materials_specular" in doc["extensions"]
    back = Material.from_gltf(doc)
    assert back.kd == pytest.approx(m.kd)
    assert back.ks == pytest.approx(m.ks)
    assert back.ns == pytest.approx(m.ns, rel=1e-6)
    assert back.d == pytest.approx(m.d)
    assert back.source == "phong"


def test_spec_gloss_read_from_gltf_keeps_the_original_factors():
    doc = {"name": "wood", "extensions": {"KHR_materials_pbrSpecularGlossiness": {
        "diffuseFactor": [0.6, 0.4, 0.2, 1.0], "specularFactor": [0.2, 0.2, 0.2], "glossinessFactor": 0.45}}}
    m = Material.from_gltf(doc)
    assert m.source == "specular_glossiness"
    assert m.specular_glossiness.specular == pytest.approx((0.2, 0.2, 0.2))
    assert m.kd == pytest.approx((0.6, 0.4, 0.2))
    assert m.roughness == pytest.approx(0.55)
    again = Material.from_gltf(m.to_gltf())
    assert again.specular_glossiness == m.specular_glossiness


def test_parse_mtl():
    text = "newmtl red_plastic\nKd 0.8 0.1 0.1\nKs 0.5 0.5 0.5\nNs 96\nd 0.5\n\nnewmtl bare\n# nothing\nKd bad values\n"
    mats = parse_mtl(text)
    assert set(mats) == {"red_plastic", "bare"}
    assert mats["red_plastic"].kd == pytest.approx((0.8, 0.1, 0.1))
    assert mats["red_plastic"].ns == 96.0 and mats["red_plastic"].d == 0.5
    assert mats["bare"].kd == pytest.approx((0.8, 0.8, 0.8))  # malformed line -> default


@pytest.mark.parametrize("suffix", [".glb", ".obj"])
def test_materials_survive_write_and_read(tmp_path, suffix):
    phong = Material.from_phong("steel", kd=(0.1, 0.1, 0.1), ks=(0.6, 0.6, 0.6), ns=200.0)
    pbr = Material.from_metallic_roughness("wood", (0.6, 0.4, 0.2, 1.0), 0.0, 0.8)
    shape = make_shape([box_part("a", [0, 0, 0], [1, 1, 1], 0), box_part("b", [3, 0, 0], [1, 1, 1], 1)])
    shape.materials = [phong, pbr]
    path = write_shape(shape, tmp_path / f"out{suffix}")
    back = load_shape(path)
    assert len(back.parts) == 2
    # OBJ readers name groups by material, so find the parts by position
    by_part = {("a" if p.vertices[:, 0].mean() < 1.5 else "b"): back.materials[p.material] for p in back.parts}
    assert by_part["a"].ks == pytest.approx(phong.ks, abs=1e-5)
    assert by_part["a"].kd == pytest.approx(phong.kd, abs=1e-5)
    assert by_part["b"].kd == pytest.approx(pbr.kd, abs=1e-5)
    if suffix == ".glb":
        assert by_part["b"].roughness == pytest.approx(0.8)
        assert "KHR_materials_specular" in read_gltf_json(path)["extensionsUsed"]
