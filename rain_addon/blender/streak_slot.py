"""The streak layer's slot in the compositor: the alpha-over of its view layer onto the haze,
and what that changes (film transparency, the Environment pass)."""

from __future__ import annotations

from . import keys
from .nodes import role_node


def add_slot(scene, tree, node, view_layer_name: str):
    """Composite the streak view layer over the hazed image of the haze group ``node`` in
    ``tree`` (premultiplied alpha-over); idempotent. Returns the alpha-over node.

    The streak layer needs a transparent film (its holdout alpha). If the film was opaque, it is
    made transparent and the main layer's background is put back before the haze from Cycles'
    Environment pass, so the sky is hazed as in an opaque-film render; all flags are restored
    when the layer is removed. The background is Image + Environment, not an alpha-over of
    Image onto Environment: Cycles' Environment pass is already weighted by the background's
    coverage (1 - alpha) at object edges; Image + Env reproduced an opaque-film render to 2e-6
    while the alpha-over was off by up to 3.4 at edge pixels (bpy 5.0.1, checked in
    tests/blender/test_compositor.py). The haze's Alpha input is then 1 (opaque).
    """
    over = role_node(tree, "streak_over")
    if over is not None:
        role_node(tree, "streak_rlayers").layer = view_layer_name
        return over
    L = tree.links
    srl = tree.nodes.new("CompositorNodeRLayers")
    srl.scene, srl.layer = scene, view_layer_name
    srl[keys.ROLE] = "streak_rlayers"
    srl.location = (node.location.x, node.location.y - 350)
    over = tree.nodes.new("CompositorNodeAlphaOver")
    over.name = over.label = "Ambient Rain Streaks Over"
    over[keys.ROLE] = "streak_over"
    over.location = (node.location.x + 250, node.location.y)
    over.inputs["Straight Alpha"].default_value = False
    targets = [lk.to_socket for lk in node.outputs["Image"].links]
    for lk in list(node.outputs["Image"].links):
        L.remove(lk)
    L.new(node.outputs["Image"], over.inputs["Background"])
    L.new(srl.outputs["Image"], over.inputs["Foreground"])
    for s in targets:
        L.new(over.outputs["Image"], s)
    over["prev_film_transparent"] = bool(scene.render.film_transparent)
    if not scene.render.film_transparent:
        scene.render.film_transparent = True
        rl = tree.nodes[node["rlayers"]]
        vl = scene.view_layers[node["view_layer"]]
        over["prev_use_pass_environment"] = bool(vl.use_pass_environment)
        vl.use_pass_environment = True
        env = tree.nodes.new("ShaderNodeMix")
        env.data_type, env.blend_type, env.clamp_factor = "RGBA", "ADD", False
        env.name = env.label = "Ambient Rain Background"
        env[keys.ROLE] = "env_over"
        env.location = (node.location.x - 150, node.location.y + 200)
        sock = {s.identifier: s for s in env.inputs}
        sock["Factor_Float"].default_value = 1.0
        for lk in list(node.inputs["Image"].links) + list(node.inputs["Alpha"].links):
            L.remove(lk)
        L.new(rl.outputs["Image"], sock["A_Color"])
        L.new(rl.outputs["Environment"], sock["B_Color"])
        L.new(next(o for o in env.outputs if o.identifier == "Result_Color"),
              node.inputs["Image"])
        node.inputs["Alpha"].default_value = 1.0
    return over


def remove_slot(scene, tree) -> None:
    """Take the streak layer out of the compositor and restore the flags it changed."""
    over = role_node(tree, "streak_over")
    if over is None:
        return
    L = tree.links
    node = role_node(tree, "haze")
    targets = [lk.to_socket for lk in over.outputs["Image"].links]
    srl = role_node(tree, "streak_rlayers")
    if srl is not None:
        tree.nodes.remove(srl)
    prev_film = bool(over.get("prev_film_transparent", True))
    prev_env = over.get("prev_use_pass_environment")
    tree.nodes.remove(over)
    for s in targets:
        L.new(node.outputs["Image"], s)
    env = role_node(tree, "env_over")
    if env is not None:
        rl = tree.nodes[node["rlayers"]]
        tree.nodes.remove(env)
        L.new(rl.outputs["Image"], node.inputs["Image"])
        L.new(rl.outputs["Alpha"], node.inputs["Alpha"])
    scene.render.film_transparent = prev_film
    vl = scene.view_layers.get(node.get("view_layer", ""))
    if vl is not None and prev_env is not None:
        vl.use_pass_environment = bool(prev_env)
