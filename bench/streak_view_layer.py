"""Issue 14's first way out, built for bench_frame's S cases: the streaks in a view layer of
their own, occluded by a depth test in the compositor (the add-on does not make it).

From a scene the add-on set up (C: the streaks as passes of the picture layer), S

- takes the rain collection out of the picture layer (its camera rays meet no streak) and
  renders it alone in a second view layer, every other collection *excluded* there (not held
  out: that layer's BVH holds the streaks and nothing else), no world (use_sky False), no
  denoising, the scene's samples or --cases S<n>'s n (ViewLayer.samples);
- gives the render material a third AOV, AOV_DEPTH = alpha x the camera's Z depth (Camera Data
  "View Z Depth", the Depth pass's measure), so the compositor has the alpha-weighted depth of
  the streaks in each pixel, AOV_DEPTH / AOV_ALPHA, from every sample (the layer's Depth pass
  is written by the first sample only: a thin streak that sample misses would have none). The
  layer's pass_alpha_threshold stays at its 0.5: at 0 the first streak a ray meets would end
  the AOV writes of that path (Cycles writes data passes and AOVs until the first surface at
  or above the threshold), dropping the streaks behind it;
- in the compositor, masks the streak layer's light and alpha by (that depth < the picture
  layer's Depth), per pixel, and feeds them to the add-on's slot in place of the picture
  layer's (empty) AOVs: out = haze((1 - a) C) + S, as today.

Objects linked straight into the scene collection cannot be excluded from a view layer; the
bench moves them into a collection of their own first (bench_frame's build, for every case),
which renders the same.
"""

from __future__ import annotations

import bpy

from rain_addon.blender import compositor, keys, streak_layer, streak_slot, streaks

VIEW_LAYER = "Ambient Rain Streaks Only"
AOV_DEPTH = "Ambient Rain Streak Depth"
_ROLE = "bench_streak_layer"


def gather_scene_objects(scene) -> None:
    """Move the user's objects linked straight into the scene collection into a collection
    (a view layer can exclude a collection, not the scene collection's own objects)."""
    loose = [o for o in scene.collection.objects if not o.get(keys.OWNED)]
    if not loose:
        return
    coll = bpy.data.collections.new("Scene Objects")
    scene.collection.children.link(coll)
    for o in loose:
        coll.objects.link(o)
        scene.collection.objects.unlink(o)


def _depth_aov(mat) -> None:
    """AOV_DEPTH = alpha x View Z Depth on the render material (Cycles' output)."""
    nt = mat.node_tree
    a = next(n for n in nt.nodes if n.bl_idname == "ShaderNodeAttribute"
             and n.attribute_name == streaks.ALPHA_ATTR)
    cam = nt.nodes.new("ShaderNodeCameraData")
    mul = nt.nodes.new("ShaderNodeMath")
    mul.operation = "MULTIPLY"
    nt.links.new(a.outputs["Fac"], mul.inputs[0])
    nt.links.new(cam.outputs["View Z Depth"], mul.inputs[1])
    aov = nt.nodes.new("ShaderNodeOutputAOV")
    aov.aov_name = AOV_DEPTH
    nt.links.new(mul.outputs[0], aov.inputs["Value"])


def _layer(scene, rain, samples: int):
    vl = scene.view_layers.new(VIEW_LAYER)
    for lc in vl.layer_collection.children:
        lc.exclude = lc.name != rain.name
    vl.use_sky = False
    vl.samples = samples
    vl.cycles.use_denoising = False
    for name, kind in ((streak_slot.AOV_LIGHT, "COLOR"), (streak_slot.AOV_ALPHA, "VALUE"),
                       (AOV_DEPTH, "VALUE")):
        aov = vl.aovs.add()
        aov.name, aov.type = name, kind
    vl.eevee.use_pass_transparent = True
    return vl


def _math(tree, op, a, b):
    n = tree.nodes.new("ShaderNodeMath")
    n[keys.ROLE] = _ROLE
    n.operation = op
    for i, v in enumerate((a, b)):
        if isinstance(v, float):
            n.inputs[i].default_value = v
        else:
            tree.links.new(v, n.inputs[i])
    return n.outputs[0]


def _masked(scene, vl, rl):
    """The streak layer's Render Layers node and its light and alpha masked by the depth test
    (Cycles' AOVs)."""
    tree = scene.compositing_node_group
    srl = tree.nodes.new("CompositorNodeRLayers")
    srl.scene, srl.layer, srl[keys.ROLE] = scene, vl.name, _ROLE
    o = srl.outputs
    z = _math(tree, "DIVIDE", o[AOV_DEPTH], _math(tree, "MAXIMUM", o[streak_slot.AOV_ALPHA],
                                                   1e-12))
    seen = _math(tree, "LESS_THAN", z, rl.outputs["Depth"])
    light = tree.nodes.new("ShaderNodeVectorMath")
    light[keys.ROLE], light.operation = _ROLE, "SCALE"
    tree.links.new(o[streak_slot.AOV_LIGHT], light.inputs[0])
    tree.links.new(seen, light.inputs["Scale"])
    return srl, light.outputs["Vector"], _math(tree, "MULTIPLY", o[streak_slot.AOV_ALPHA], seen)


def build(scene, samples: int = 0) -> dict:
    """Turn a scene set up by the add-on (C) into S; returns bench_frame's pass outputs (the
    masked light and alpha the slot reads, the layer's alpha before the mask, the picture's
    Depth). remove() takes it out again."""
    ob = streaks._object(scene)
    _depth_aov(ob.material_slots[0].material)
    rain = streak_layer.find_collection(scene, "rain")
    node = compositor.haze_node(scene)
    tree = scene.compositing_node_group
    rl = streak_slot.render_layers(scene, tree, node)
    main = scene.view_layers[rl.layer]
    main.layer_collection.children[rain.name].exclude = True
    vl = _layer(scene, rain, samples)
    srl, light, alpha = _masked(scene, vl, rl)
    if scene.render.engine != "CYCLES":   # EEVEE: the Transparent pass, no depth test
        srl.layer = srl.layer
        sep = tree.nodes.new("CompositorNodeSeparateColor")
        sep[keys.ROLE] = _ROLE
        tree.links.new(srl.outputs["Transparent"], sep.inputs[0])
        light, alpha = srl.outputs["Transparent"], sep.outputs["Alpha"]
    for lk in list(tree.links):       # the slot reads the streak layer in place of the picture's
        if lk.from_node == rl and lk.from_socket.name == streak_slot.AOV_LIGHT:
            tree.links.new(light, lk.to_socket)
        elif lk.from_node == rl and lk.from_socket.name == streak_slot.AOV_ALPHA:
            tree.links.new(alpha, lk.to_socket)
    raw = alpha if scene.render.engine != "CYCLES" else srl.outputs[streak_slot.AOV_ALPHA]
    return {"light": light, "alpha": alpha, "raw": raw, "depth": rl.outputs["Depth"]}


def remove(scene) -> None:
    """Take S out again (its layer and compositor nodes; the set-up it changed is made anew
    by the add-on's next set-up)."""
    vl = scene.view_layers.get(VIEW_LAYER)
    if vl is not None:
        scene.view_layers.remove(vl)
    tree = scene.compositing_node_group
    for n in [n for n in tree.nodes if n.get(keys.ROLE) == _ROLE] if tree is not None else ():
        tree.nodes.remove(n)

