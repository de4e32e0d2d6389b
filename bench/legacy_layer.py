"""The earlier design of the streak layer, rebuilt for bench_frame's comparison (the add-on no
longer makes it; it converts a file that has it, which is how bench_frame takes it out again).

A second view layer renders only the streaks, every user collection a holdout there and the
scene collection's objects linked into a holdout collection of the add-on's; the user's layer
excludes the rain; the film is made transparent, the Environment pass added back before the haze,
and the streak layer alpha-overed onto the hazed picture. The streak object shows the streak
material (the mesh's own), Cycles' minimum transparent bounces are raised to 64.
"""

from __future__ import annotations

import bpy

from rain_addon.blender import compositor, keys, streak_layer, streaks

VIEW_LAYER = "Ambient Rain Streaks"
HOLDOUT = "Ambient Rain Holdout"


def _holdout_collection(scene):
    hold = bpy.data.collections.new(HOLDOUT)
    hold[keys.OWNED], hold[keys.ROLE] = True, "holdout"
    scene.collection.children.link(hold)
    for ob in scene.collection.objects:
        if not ob.get(keys.OWNED):
            hold.objects.link(ob)
    return hold


def _streak_view_layer(scene, rain, hold):
    vl = scene.view_layers.new(VIEW_LAYER)
    for lc in vl.layer_collection.children:
        lc.holdout = lc.name != rain.name
        lc.exclude = False
    return vl


def _slot(scene, vl):
    """The earlier alpha-over (premultiplied) of the streak layer onto the haze, with the
    picture's background put back as Image + Environment for the opaque film."""
    tree = scene.compositing_node_group
    node = compositor.haze_node(scene)
    rl = tree.nodes[node["rlayers"]]
    main = scene.view_layers[node["view_layer"]]
    srl = tree.nodes.new("CompositorNodeRLayers")
    srl.scene, srl.layer, srl[keys.ROLE] = scene, vl.name, "streak_rlayers"
    over = tree.nodes.new("CompositorNodeAlphaOver")
    over[keys.ROLE] = "streak_over"
    over.inputs["Straight Alpha"].default_value = False
    over["prev_film_transparent"] = bool(scene.render.film_transparent)
    over["prev_use_pass_environment"] = bool(main.use_pass_environment)
    targets = [lk.to_socket for lk in node.outputs["Image"].links]
    for lk in list(node.outputs["Image"].links) + list(node.inputs["Image"].links) \
            + list(node.inputs["Alpha"].links):
        tree.links.remove(lk)
    tree.links.new(node.outputs["Image"], over.inputs["Background"])
    tree.links.new(srl.outputs["Image"], over.inputs["Foreground"])
    for s in targets:
        tree.links.new(over.outputs["Image"], s)
    scene.render.film_transparent = True
    main.use_pass_environment = True
    env = tree.nodes.new("ShaderNodeMix")
    env.data_type, env.blend_type, env.clamp_factor = "RGBA", "ADD", False
    env[keys.ROLE] = "env_over"
    sock = {s.identifier: s for s in env.inputs}
    sock["Factor_Float"].default_value = 1.0
    tree.links.new(rl.outputs["Image"], sock["A_Color"])
    tree.links.new(rl.outputs["Environment"], sock["B_Color"])
    tree.links.new(next(o for o in env.outputs if o.identifier == "Result_Color"),
                   node.inputs["Image"])
    node.inputs["Alpha"].default_value = 1.0
    return srl


def build(scene):
    """Turn a scene set up by the add-on into the earlier design; returns the streak layer's
    Render Layers node (for its raw pass). api.build_streaks or api.remove_streaks takes it out
    again (the add-on converts such files)."""
    streak_layer.set_streak_layer(scene, False)
    ob = streaks._object(scene)
    ob.material_slots[0].link = "DATA"            # the streak material: emission over alpha
    rain = streak_layer.find_collection(scene, "rain")
    node = compositor.haze_node(scene)
    main = scene.view_layers[node["view_layer"]]
    main.layer_collection.children[rain.name].exclude = True
    hold = _holdout_collection(scene)
    main.layer_collection.children[hold.name].exclude = True
    vl = _streak_view_layer(scene, rain, hold)
    state = scene[keys.STREAKS_STATE]
    state["min_transparent_bounces"] = int(scene.cycles.min_transparent_bounces)
    scene.cycles.min_transparent_bounces = 64
    return _slot(scene, vl)


def variant(scene, case: str) -> None:
    """bench_frame's cheaper variants of the earlier layer: 'L0' only the streaks in it (every
    other collection excluded), 'L4' 4 samples. 'B' is the earlier layer as it was."""
    vl = scene.view_layers[VIEW_LAYER]
    rain = streak_layer.find_collection(scene, "rain")
    if case == "L0":
        for lc in vl.layer_collection.children:
            lc.exclude = lc.name != rain.name
    elif case == "L4":
        vl.samples = 4
