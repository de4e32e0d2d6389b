"""The streak material: Transparent and Emission mixed by the mesh's rain_alpha, emission
strength rain_emission and colour rain_color, blended in EEVEE with no shadow (the same pixels
in Cycles)."""

from __future__ import annotations

import bpy

from . import keys

MATERIAL_NAME = "Ambient Rain Streaks"
ALPHA_ATTR, EMISSION_ATTR = "rain_alpha", "rain_emission"
#: FACE FLOAT_COLOR: the streak's colour (emission / its largest channel; white from the sky).
COLOR_ATTR = "rain_color"


def streak_material():
    """The add-on's streak material (made once, found by its owner key)."""
    mat = bpy.data.materials.get(MATERIAL_NAME)
    if mat is not None and mat.get(keys.OWNED):
        _eevee_settings(mat)      # a material saved before these settings gets them too
        colour_node(mat.node_tree)
        return mat
    mat = bpy.data.materials.new(MATERIAL_NAME)
    mat[keys.OWNED] = True
    _eevee_settings(mat)
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    mix = nt.nodes.new("ShaderNodeMixShader")
    tr = nt.nodes.new("ShaderNodeBsdfTransparent")
    em = nt.nodes.new("ShaderNodeEmission")
    a = nt.nodes.new("ShaderNodeAttribute")
    e = nt.nodes.new("ShaderNodeAttribute")
    a.attribute_type = e.attribute_type = "GEOMETRY"
    a.attribute_name, e.attribute_name = ALPHA_ATTR, EMISSION_ATTR
    tr.inputs["Color"].default_value = (1, 1, 1, 1)
    em.inputs["Color"].default_value = (1, 1, 1, 1)
    for n, x, y in ((a, -600, 200), (e, -600, -200), (tr, -300, 100), (em, -300, -100),
                    (mix, 0, 0), (out, 250, 0)):
        n.location = (x, y)
    L = nt.links
    L.new(a.outputs["Fac"], mix.inputs["Fac"])
    L.new(e.outputs["Fac"], em.inputs["Strength"])
    L.new(tr.outputs["BSDF"], mix.inputs[1])
    L.new(em.outputs["Emission"], mix.inputs[2])
    L.new(mix.outputs["Shader"], out.inputs["Surface"])
    colour_node(nt)
    return mat


def colour_node(nt) -> None:
    """The streak colour (COLOR_ATTR) into the Emission's colour, once (a material saved
    before colour gets it too)."""
    if any(n.bl_idname == "ShaderNodeAttribute" and n.attribute_name == COLOR_ATTR
           for n in nt.nodes):
        return
    em = next((n for n in nt.nodes if n.bl_idname == "ShaderNodeEmission"), None)
    if em is None:
        return
    c = nt.nodes.new("ShaderNodeAttribute")
    c.attribute_type, c.attribute_name, c.location = "GEOMETRY", COLOR_ATTR, (-600, -400)
    nt.links.new(c.outputs["Color"], em.inputs["Color"])


def _eevee_settings(mat) -> None:
    """EEVEE draws the material as Cycles does: alpha-blended ('BLENDED'; 'DITHERED' is
    stochastic alpha, a streak of alpha 0.05 is then noise at few samples), every overlapping
    streak of the one mesh blended (use_transparency_overlap; without it only the front one
    is), both faces (the quads face the camera, with either winding). No shadow: the
    object's visible_shadow (_object). Cycles ignores these settings."""
    for attr, value in (("surface_render_method", "BLENDED"),
                        ("use_transparency_overlap", True), ("use_backface_culling", False)):
        if getattr(mat, attr) != value:
            setattr(mat, attr, value)
