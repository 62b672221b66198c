"""Material classes from names (issue #28), on the names the shared models really use."""

import json
from collections import Counter

import pytest

from vizcraft.materials.classes import CLASSES, material_class, name_words

from tests.helpers import SHARED_MODELS, requires_shared

# every distinct class-bearing material name of the 216 shared models, with its class
REAL = {
    "wood": ["DarkWood", "DarkWood.005", "LightWood", "Wood", "Wood.014", "Wood1", "Wood_Dark", "Wood_Light",
             "wood", "woodDark"],
    "metal": ["DarkMetal", "DarkSteel", "LightMetal", "LightSteel", "Metal.001", "Pole.002", "Steel", "metal",
              "metalDark", "metalLight", "metalMedium", "pipe"],
    "glass": ["Glass", "Glass.002", "Window", "Windows", "glass"],
    "fabric": ["Comforter", "ComforterLight", "Couch_Beige", "Couch_BeigeDark", "Cushin", "Cushing", "Fabric",
               "Mattress", "PillowCover", "Sail", "Sheets.001", "Sofa", "carpet", "carpetDarker", "carpetWhite",
               "fur"],
    "paper": ["Cover1", "Cover4.001", "Pages", "Pages.001"],
    "light": ["Light", "Light.002", "Lights", "TrafficLight", "lamp"],
    "plant": ["Plant_Green", "plant"],
    "rubber": ["Wheel", "Wheels"],
    "stone": ["Coal"],
}
# colours, numbers, defaults and part names that do not say what the part is made of
UNCLASSED = ["Black", "Grey", "DarkRed", "LightOrange", "F2F2F2", "White.002", "Material_22", "Material.003",
             "Material", "_defaultMat", "colormap", "Body", "Main", "Main_Light", "Details", "Top.001", "KitchenTop",
             "Base", "Handle", "Bumper", "alien", "", None]


@pytest.mark.parametrize("cls,names", sorted(REAL.items()))
def test_real_names_get_their_class(cls, names):
    assert cls in CLASSES
    assert {n: material_class(n) for n in names} == {n: cls for n in names}


@pytest.mark.parametrize("name", UNCLASSED)
def test_colours_numbers_and_part_names_have_no_class(name):
    assert material_class(name) is None


def test_light_is_a_shade_unless_it_names_the_source():
    assert material_class("LightWood") == "wood" and material_class("ComforterLight") == "fabric"
    assert material_class("Main_Light") is None and material_class("Light") == "light"
    assert name_words("DarkWood.005") == ["dark", "wood"] and name_words("metalDark") == ["metal", "dark"]


@requires_shared()
def test_every_shared_material_name_is_covered():
    names = Counter(m["name"] for e in json.loads((SHARED_MODELS / "index.json").read_text())
                    for m in e["materials"])
    classed = {n for n in names if material_class(n) is not None}
    listed = {n for ns in REAL.values() for n in ns}
    assert listed <= classed
    # 87 of the 162 distinct names; the classed ones are most material uses (not only rare names)
    assert len(names) == 162 and len(classed) == 87
    uses = sum(names.values())
    assert sum(names[n] for n in classed) / uses > 0.5
