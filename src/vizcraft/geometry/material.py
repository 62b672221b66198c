"""One material record that keeps every view of a surface material.

Files describe materials in three dialects, and the tools need all of them:

* glTF metallic-roughness (``baseColorFactor``, ``metallicFactor``, ``roughnessFactor``,
  alpha, ``KHR_materials_transmission``) — what the renderer and GLB export use;
* glTF ``KHR_materials_pbrSpecularGlossiness`` (diffuse, specular, glossiness) — read
  straight from the file, because trimesh converts it lossily;
* Wavefront MTL Phong (``Kd``, ``Ks``, ``Ns``, ``d``) — what the material memex's
  descriptor (thesis ch. 6) is defined on.

:class:`Material` stores the view the file gave (``source``) and derives the others with the
conversions below, so each tool reads the view it needs. Colours are linear RGB in [0, 1]
in every view (MTL values are taken as given, the convention of most converters).

Conversions (documented in docs/file-formats.md, tested in ``tests/geometry/test_material.py``):

* metallic-roughness -> Phong: ``Kd = base * (1 - metallic)``,
  ``Ks = lerp(0.04, base, metallic)`` (the Fresnel F0), Blinn-Phong exponent from the GGX
  width ``a = roughness**2`` as ``Ns = 2 / a**2 - 2`` clamped to [0, 1000],
  ``d = alpha * (1 - transmission)``.
* Phong -> metallic-roughness: treat (Kd, Ks) as specular-glossiness and solve for
  metallic (below); ``roughness = (2 / (Ns + 2)) ** 0.25`` inverts the exponent mapping.
* specular-glossiness -> metallic-roughness: the Khronos reference conversion — solve the
  quadratic for ``metallic`` from perceived brightness of diffuse and specular, blend the
  base colour from the diffuse and specular estimates by ``metallic**2``,
  ``roughness = 1 - glossiness``.
* Phong written back to glTF keeps its specular colour exactly with
  ``KHR_materials_specular``: ``metallic = 0``, ``base = Kd``,
  ``specularColorFactor = Ks / 0.04`` (F0 of a dielectric of IOR 1.5 is 0.04), which a
  reader turns back into ``Ks = min(0.04 * specularColorFactor, 1) * specularFactor``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

DIELECTRIC_F0 = 0.04
MAX_SHININESS = 1000.0
_EPS = 1e-6

SOURCES = ("metallic_roughness", "specular_glossiness", "phong", "vertex_color", "default")


def _rgb(value, n: int = 3) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.size < n:
        arr = np.concatenate([arr, np.ones(n - arr.size)])
    arr = np.clip(np.nan_to_num(arr[:n], nan=1.0), 0.0, 1.0)
    return tuple(float(x) for x in arr)


def _perceived_brightness(rgb) -> float:
    r, g, b = rgb[:3]
    return math.sqrt(0.299 * r * r + 0.587 * g * g + 0.114 * b * b)


def shininess_from_roughness(roughness: float) -> float:
    """Blinn-Phong exponent ``Ns`` equivalent to a GGX ``roughness`` in [0, 1]."""
    a = max(float(roughness) ** 2, _EPS)
    return float(min(max(2.0 / (a * a) - 2.0, 0.0), MAX_SHININESS))


def roughness_from_shininess(shininess: float) -> float:
    """Inverse of :func:`shininess_from_roughness` (exact inside the clamp range)."""
    ns = min(max(float(shininess), 0.0), MAX_SHININESS)
    return float((2.0 / (ns + 2.0)) ** 0.25)


def metallic_roughness_from_specular_glossiness(
    diffuse, specular, glossiness: float
) -> tuple[tuple[float, float, float], float, float]:
    """Khronos conversion from specular-glossiness to (base colour RGB, metallic, roughness).

    Parameters
    ----------
    diffuse, specular : (3,) linear RGB in [0, 1]
    glossiness : float in [0, 1]
    """
    diffuse = np.asarray(_rgb(diffuse))
    specular = np.asarray(_rgb(specular))
    one_minus_spec = 1.0 - float(specular.max())
    pd, ps = _perceived_brightness(diffuse), _perceived_brightness(specular)
    if ps < DIELECTRIC_F0:
        metallic = 0.0
    else:
        a = DIELECTRIC_F0
        b = pd * one_minus_spec / (1.0 - a) + ps - 2.0 * a
        c = a - ps
        disc = max(b * b - 4.0 * a * c, 0.0)
        metallic = float(np.clip((-b + math.sqrt(disc)) / (2.0 * a), 0.0, 1.0))
    from_diffuse = diffuse * one_minus_spec / (1.0 - DIELECTRIC_F0) / max(1.0 - metallic, _EPS)
    from_specular = (specular - DIELECTRIC_F0 * (1.0 - metallic)) / max(metallic, _EPS)
    t = metallic * metallic
    base = np.clip(from_diffuse * (1.0 - t) + from_specular * t, 0.0, 1.0)
    roughness = float(np.clip(1.0 - glossiness, 0.0, 1.0))
    return tuple(float(x) for x in base), metallic, roughness


@dataclass(frozen=True)
class SpecularGlossiness:
    """The ``KHR_materials_pbrSpecularGlossiness`` view (factors only)."""

    diffuse: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    specular: tuple[float, float, float] = (1.0, 1.0, 1.0)
    glossiness: float = 1.0


@dataclass(frozen=True)
class Material:
    """A surface material with its metallic-roughness, Phong and (if any) spec-gloss views.

    Build one with :meth:`from_metallic_roughness`, :meth:`from_phong`,
    :meth:`from_specular_glossiness` or :meth:`from_gltf`; the other views are derived.

    Examples
    --------
    >>> m = Material.from_phong("steel", kd=(0.1, 0.1, 0.1), ks=(0.8, 0.8, 0.8), ns=200)
    >>> round(m.metallic, 2) > 0.5
    True
    >>> Material.from_gltf(m.to_gltf()).ks == m.ks
    True
    """

    name: str = "default"
    # metallic-roughness view (what renderers and GLB use)
    base_color: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    metallic: float = 0.0
    roughness: float = 1.0
    transmission: float = 0.0
    # Phong view (what the material descriptor uses)
    kd: tuple[float, float, float] = (0.8, 0.8, 0.8)
    ks: tuple[float, float, float] = (0.04, 0.04, 0.04)
    ns: float = 0.0
    d: float = 1.0
    # the file's specular-glossiness factors, when it had them
    specular_glossiness: SpecularGlossiness | None = None
    # the colour a (palette) texture gives the part this material is attached to: the
    # texture's dominant colour over the part's surface, linear RGBA; None when untextured
    texture_color: tuple[float, float, float, float] | None = None
    has_texture: bool = False
    source: str = "default"
    extras: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_metallic_roughness(
        cls,
        name: str,
        base_color=(0.8, 0.8, 0.8, 1.0),
        metallic: float = 0.0,
        roughness: float = 1.0,
        transmission: float = 0.0,
        **kwargs,
    ) -> "Material":
        base = _rgb(base_color, 4)
        metallic = float(np.clip(metallic, 0.0, 1.0))
        roughness = float(np.clip(roughness, 0.0, 1.0))
        transmission = float(np.clip(transmission, 0.0, 1.0))
        rgb = np.asarray(base[:3])
        kd = rgb * (1.0 - metallic)
        ks = DIELECTRIC_F0 * (1.0 - metallic) + rgb * metallic
        return cls(
            name=name,
            base_color=base,
            metallic=metallic,
            roughness=roughness,
            transmission=transmission,
            kd=_rgb(kd),
            ks=_rgb(ks),
            ns=shininess_from_roughness(roughness),
            d=float(base[3] * (1.0 - transmission)),
            source=kwargs.pop("source", "metallic_roughness"),
            **kwargs,
        )

    @classmethod
    def from_phong(cls, name: str, kd=(0.8, 0.8, 0.8), ks=(0.0, 0.0, 0.0), ns: float = 10.0,
                   d: float = 1.0, **kwargs) -> "Material":
        kd, ks = _rgb(kd), _rgb(ks)
        ns = float(min(max(ns, 0.0), MAX_SHININESS))
        d = float(np.clip(d, 0.0, 1.0))
        roughness = roughness_from_shininess(ns)
        base, metallic, _ = metallic_roughness_from_specular_glossiness(kd, ks, 1.0 - roughness)
        return cls(
            name=name,
            base_color=(*base, d),
            metallic=metallic,
            roughness=roughness,
            transmission=0.0,
            kd=kd,
            ks=ks,
            ns=ns,
            d=d,
            source="phong",
            **kwargs,
        )

    @classmethod
    def from_specular_glossiness(cls, name: str, diffuse=(1, 1, 1, 1), specular=(1, 1, 1),
                                 glossiness: float = 1.0, **kwargs) -> "Material":
        diffuse4 = _rgb(diffuse, 4)
        specular3 = _rgb(specular)
        glossiness = float(np.clip(glossiness, 0.0, 1.0))
        base, metallic, roughness = metallic_roughness_from_specular_glossiness(
            diffuse4[:3], specular3, glossiness
        )
        return cls(
            name=name,
            base_color=(*base, diffuse4[3]),
            metallic=metallic,
            roughness=roughness,
            kd=tuple(diffuse4[:3]),
            ks=specular3,
            ns=shininess_from_roughness(roughness),
            d=diffuse4[3],
            specular_glossiness=SpecularGlossiness(diffuse4, specular3, glossiness),
            source="specular_glossiness",
            **kwargs,
        )

    @classmethod
    def from_gltf(cls, gltf: dict, name: str | None = None) -> "Material":
        """Read a glTF 2.0 material object (a dict as in the file's JSON)."""
        gltf = gltf or {}
        name = name or gltf.get("name") or "material"
        ext = gltf.get("extensions") or {}
        pbr = gltf.get("pbrMetallicRoughness") or {}
        has_texture = "baseColorTexture" in pbr
        alpha_mode = gltf.get("alphaMode", "OPAQUE")
        if "KHR_materials_pbrSpecularGlossiness" in ext:
            sg = ext["KHR_materials_pbrSpecularGlossiness"]
            has_texture = has_texture or "diffuseTexture" in sg
            m = cls.from_specular_glossiness(
                name,
                diffuse=sg.get("diffuseFactor", [1, 1, 1, 1]),
                specular=sg.get("specularFactor", [1, 1, 1]),
                glossiness=sg.get("glossinessFactor", 1.0),
                has_texture=has_texture,
            )
        elif "KHR_materials_specular" in ext and float(pbr.get("metallicFactor", 1.0)) == 0.0:
            # written by to_gltf() from a Phong material: the specular colour is exact
            spec = ext["KHR_materials_specular"]
            factor = float(spec.get("specularFactor", 1.0))
            color = np.asarray(spec.get("specularColorFactor", [1, 1, 1]), dtype=float)
            ks = np.minimum(DIELECTRIC_F0 * color, 1.0) * factor
            base = _rgb(pbr.get("baseColorFactor", [1, 1, 1, 1]), 4)
            m = cls.from_phong(
                name,
                kd=base[:3],
                ks=ks,
                ns=shininess_from_roughness(float(pbr.get("roughnessFactor", 1.0))),
                d=base[3],
                has_texture=has_texture,
            )
        else:
            transmission = float((ext.get("KHR_materials_transmission") or {}).get(
                "transmissionFactor", 0.0))
            m = cls.from_metallic_roughness(
                name,
                base_color=pbr.get("baseColorFactor", [1, 1, 1, 1]),
                metallic=float(pbr.get("metallicFactor", 1.0)),
                roughness=float(pbr.get("roughnessFactor", 1.0)),
                transmission=transmission,
                has_texture=has_texture,
            )
        if alpha_mode == "OPAQUE" and m.base_color[3] < 1.0:
            # glTF ignores alpha in OPAQUE mode; so do we
            m = replace(m, base_color=(*m.base_color[:3], 1.0), d=1.0 - m.transmission)
        return m

    # ------------------------------------------------------------------ views out
    @property
    def display_color(self) -> tuple[float, float, float, float]:
        """Linear RGBA a viewer should show: base colour times the texture's colour."""
        if self.texture_color is None:
            return self.base_color
        return tuple(float(a * b) for a, b in zip(self.base_color, self.texture_color))

    def with_texture_color(self, rgba) -> "Material":
        return replace(self, texture_color=_rgb(rgba, 4))

    def to_gltf(self) -> dict:
        """A glTF 2.0 material dict. Phong materials carry ``KHR_materials_specular``."""
        base = list(self.display_color)
        out: dict[str, Any] = {"name": self.name, "doubleSided": True}
        ext: dict[str, Any] = {}
        if self.source == "phong":
            out["pbrMetallicRoughness"] = {
                "baseColorFactor": [*self.kd, self.d],
                "metallicFactor": 0.0,
                "roughnessFactor": roughness_from_shininess(self.ns),
            }
            ext["KHR_materials_specular"] = {
                "specularFactor": 1.0,
                "specularColorFactor": [float(k / DIELECTRIC_F0) for k in self.ks],
            }
            alpha = self.d
        else:
            out["pbrMetallicRoughness"] = {
                "baseColorFactor": base,
                "metallicFactor": self.metallic,
                "roughnessFactor": self.roughness,
            }
            if self.transmission > 0:
                ext["KHR_materials_transmission"] = {"transmissionFactor": self.transmission}
            if self.specular_glossiness is not None:
                sg = self.specular_glossiness
                ext["KHR_materials_pbrSpecularGlossiness"] = {
                    "diffuseFactor": list(sg.diffuse),
                    "specularFactor": list(sg.specular),
                    "glossinessFactor": sg.glossiness,
                }
            alpha = base[3]
        if alpha < 1.0:
            out["alphaMode"] = "BLEND"
        if ext:
            out["extensions"] = ext
        return out

    def to_mtl(self) -> str:
        """The body of an MTL ``newmtl`` block (Phong view)."""
        kd = self.kd if self.texture_color is None else tuple(
            a * b for a, b in zip(self.kd, self.texture_color[:3]))
        return (
            f"newmtl {mtl_safe_name(self.name)}\n"
            f"Kd {kd[0]:.6f} {kd[1]:.6f} {kd[2]:.6f}\n"
            f"Ks {self.ks[0]:.6f} {self.ks[1]:.6f} {self.ks[2]:.6f}\n"
            f"Ns {self.ns:.6f}\n"
            f"d {self.d:.6f}\n"
            "illum 2\n"
        )

    # ------------------------------------------------------------------ (de)serialise
    def to_dict(self) -> dict:
        out = {
            "name": self.name,
            "base_color": list(self.base_color),
            "metallic": self.metallic,
            "roughness": self.roughness,
            "transmission": self.transmission,
            "kd": list(self.kd),
            "ks": list(self.ks),
            "ns": self.ns,
            "d": self.d,
            "texture_color": None if self.texture_color is None else list(self.texture_color),
            "has_texture": self.has_texture,
            "source": self.source,
        }
        if self.specular_glossiness is not None:
            sg = self.specular_glossiness
            out["specular_glossiness"] = {"diffuse": list(sg.diffuse),
                                          "specular": list(sg.specular),
                                          "glossiness": sg.glossiness}
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "Material":
        d = dict(d)
        sg = d.pop("specular_glossiness", None)
        tc = d.pop("texture_color", None)
        return cls(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()},
            texture_color=None if tc is None else tuple(tc),
            specular_glossiness=None if sg is None else SpecularGlossiness(
                tuple(sg["diffuse"]), tuple(sg["specular"]), float(sg["glossiness"])),
        )


def mtl_safe_name(name: str) -> str:
    """MTL names may not contain whitespace."""
    return "_".join(str(name).split()) or "material"


def parse_mtl(text: str) -> dict[str, Material]:
    """Parse MTL text into Phong materials by name (Kd, Ks, Ns, d / Tr; maps noted)."""
    materials: dict[str, dict] = {}
    current: dict | None = None
    for raw in text.splitlines():
        parts = raw.strip().split()
        if not parts or parts[0].startswith("#"):
            continue
        key, args = parts[0], parts[1:]
        if key == "newmtl":
            current = materials.setdefault(" ".join(args) or "material", {})
            continue
        if current is None:
            continue
        try:
            if key in ("Kd", "Ks"):
                current[key] = [float(x) for x in args[:3]]
            elif key == "Ns":
                current["Ns"] = float(args[0])
            elif key == "d":
                current["d"] = float(args[0])
            elif key == "Tr":
                current.setdefault("d", 1.0 - float(args[0]))
            elif key.lower() == "map_kd":
                current["map_Kd"] = " ".join(args)
        except (ValueError, IndexError):
            continue  # a malformed line leaves that value at its default
    out = {}
    for name, v in materials.items():
        out[name] = Material.from_phong(
            name, kd=v.get("Kd", (0.8, 0.8, 0.8)), ks=v.get("Ks", (0, 0, 0)),
            ns=v.get("Ns", 10.0), d=v.get("d", 1.0), has_texture="map_Kd" in v,
        )
    return out
