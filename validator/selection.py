"""Which shader effects an asset is validated with: from its settings, material and scene.

An effect is *supported* when the exported data makes it possible, and *used* when the asset
also asks for it — never everything-on by habit (Filament / glTF-Sample-Viewer: defines from
the data). Per effect:

- normal_map: supported when the bound material wires a tangent-space normal map and the mesh
  has uvs and tangents; used whenever supported (an engine binds what the USD wires).
- parallax: supported when the material has a height map (and uvs / tangents); used when
  ``settings.effects`` lists "parallax". Self-shadowing of the height field goes with it only
  when shadows are used too (it shadows from the lights).
- shadows: supported when a light of the scene casts shadows; used when ``settings.effects``
  also lists "shadows" (the asset's declared need; the scene's default key light casts shadows
  for every asset, so an asset that does not ask for them is reported with the pass it saved).
- reflection: supported when a baked cube map was found and the material's reflectivity is
  > 0; used whenever supported.

``measure_cost`` renders one view with everything supported and with the chosen set (each
drawn once untimed first: the JIT of a new variant is not a per-frame cost) and reports the
difference: the time effect selection saves per frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

from .scene import Effects, Light, Material, RenderMesh

EFFECT_NAMES = ("normal_map", "parallax", "shadows", "reflection")


@dataclass
class EffectSelection:
    chosen: Effects  # the candidate's draw
    supported: Effects  # every effect the data supports
    reference: Effects  # the hi-poly's draw: the chosen lighting effects, no maps
    used: list[str]
    reasons: dict[str, str]  # effect -> why it is (not) used
    supported_names: list[str]
    cost: dict = field(default_factory=dict)  # measured: {"view", "chosen_ms", "all_ms", "saved_ms"}

    @property
    def skipped(self) -> list[str]:
        return [e for e in self.supported_names if e not in self.used]

    def as_dict(self) -> dict:
        return {"used": list(self.used), "supported": list(self.supported_names), "skipped_supported": self.skipped,
                "reasons": dict(self.reasons), "chosen_defines": self.chosen.defines(),
                "cost_ms": dict(self.cost)}


def select_effects(settings: dict, mesh: RenderMesh, material: Material, lights: tuple[Light, ...],
                   scene_source: str, config) -> EffectSelection:
    """The effect set for one asset (see the module docstring)."""
    asked = set(settings.get("effects") or ())
    base = dict(shading="phong", **config.effects_kwargs())
    reasons: dict[str, str] = {}
    sup: dict[str, bool] = {}
    use: dict[str, bool] = {}

    has_uv_t = mesh.uvs is not None and mesh.tangents is not None
    sup["normal_map"] = material.normal_map is not None and has_uv_t
    use["normal_map"] = sup["normal_map"]
    if sup["normal_map"]:
        reasons["normal_map"] = "the material wires a tangent-space normal map"
    elif material.normal_map is not None:
        reasons["normal_map"] = "normal map present but the mesh has no uvs / tangents"
    else:
        reasons["normal_map"] = "no normal map in the material"

    sup["parallax"] = material.height_map is not None and has_uv_t
    use["parallax"] = sup["parallax"] and "parallax" in asked
    if not sup["parallax"]:
        reasons["parallax"] = "no height map" if material.height_map is None else "no uvs / tangents"
    elif use["parallax"]:
        reasons["parallax"] = f"height map present and settings.effects lists parallax ({config.parallax_mode})"
    else:
        reasons["parallax"] = "height map present but settings.effects does not list parallax"

    casting = any(l.casts_shadows for l in lights)
    sup["shadows"] = casting
    use["shadows"] = casting and "shadows" in asked
    if not casting:
        reasons["shadows"] = "no light casts shadows"
    elif use["shadows"]:
        reasons["shadows"] = "a light casts shadows and settings.effects lists shadows"
    else:
        reasons["shadows"] = (f"the {scene_source} scene has a shadow-casting light but settings.effects does not "
                              "ask for shadows")

    sup["reflection"] = material.environment is not None and material.reflectivity > 0
    use["reflection"] = sup["reflection"]
    if material.reflectivity <= 0:
        reasons["reflection"] = "material is not reflective (reflectivity 0)"
    elif material.environment is None:
        reasons["reflection"] = "material is reflective but no environment cube map was baked"
    else:
        reasons["reflection"] = f"reflectivity {material.reflectivity:g} and a baked cube map"

    def effects(on: dict) -> Effects:
        par = config.parallax_mode if on["parallax"] else None
        return Effects(normal_map="tangent" if on["normal_map"] else None, shadows=on["shadows"], parallax=par,
                       parallax_self_shadow=bool(par in ("steep", "pom") and on["shadows"]),
                       reflection=on["reflection"], **base)

    if getattr(config, "effect_selection", "chosen") == "all":
        use = dict(sup)
        for e in EFFECT_NAMES:
            if sup[e]:
                reasons[e] += " (config effect_selection = 'all')"
    chosen = effects(use)
    supported = effects(sup)
    reference = replace(chosen, normal_map=None, parallax=None, parallax_self_shadow=False)
    return EffectSelection(chosen, supported, reference, [e for e in EFFECT_NAMES if use[e]], reasons,
                           [e for e in EFFECT_NAMES if sup[e]])


def measure_cost(renderer, mesh, material, camera, lights, selection: EffectSelection, size, view_name: str,
                 **render_kw) -> dict:
    """ms per frame of the chosen vs the all-supported variant on one view (each warmed up first).

    When the chosen set is everything supported nothing is rendered: the saving is 0.
    """
    out = {"view": view_name}
    if selection.chosen == selection.supported:
        return dict(out, chosen_ms=None, all_ms=None, saved_ms=0.0, note="every supported effect is used")
    for label, eff in (("chosen_ms", selection.chosen), ("all_ms", selection.supported)):
        renderer.render(mesh, material, camera, lights, eff, size=size, **render_kw)  # compile + JIT + upload
        res = renderer.render(mesh, material, camera, lights, eff, size=size, **render_kw)
        out[label] = round(res.timings["total"], 2)
    out["saved_ms"] = round(out["all_ms"] - out["chosen_ms"], 2)
    out["skipped"] = selection.skipped
    return out


__all__ = ["EffectSelection", "select_effects", "measure_cost", "EFFECT_NAMES"]
