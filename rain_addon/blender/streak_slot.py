"""The streaks' slot in the compositor: the picture layer's streak passes put over the hazed
picture, as the paper has it (streaks composited over the hazed background, themselves
unhazed).

With C, alpha_C the picture layer's Image and Alpha, (S, a) the streaks' premultiplied light
and coverage and X the picture without them (premultiplied, alpha alpha_X), the haze group gets
X and alpha_X (its airlight is weighted by alpha_X: only what the streaks leave of the
background gets it), and the slot adds the streaks back:

    out = haze(X, alpha_X) + S,   alpha = alpha_X + a

Each engine brings (S, a) its own way (streak_layer.py); the slot reads both, and the engine
that does not render a pass leaves it zero:

- Cycles: S, a = the AOVs AOV_LIGHT and min(AOV_ALPHA, 1); the streaks are not in C, so
  X = (1 - a) C, alpha_X = (1 - a) alpha_C.
- EEVEE: S, a = the Transparent pass (RGB, alpha); the streaks are in C = S + (1 - a) (...),
  so X = C - S, alpha_X = alpha_C - a.

Both at once: X = (1 - a_aov)(C - S_tr), alpha_X = (1 - a_aov)(alpha_C - a_tr). Cycles' Render
Layers node has no Transparent output: the slot's inputs from it default to zero, and its link
is made again whenever the engine is EEVEE (ensure_transparent_link: at set-up, when the engine
changes in the UI, and before each render).
"""

from __future__ import annotations

from . import haze_record, keys
from .nodes import math_node, role_node

#: The shader AOVs of the picture layer (Cycles): alpha x emission (colour) and alpha (value).
AOV_LIGHT = "Ambient Rain Streak Light"
AOV_ALPHA = "Ambient Rain Streak Alpha"
#: Engines whose picture layer carries the streaks in its Transparent pass.
EEVEE_ENGINES = ("BLENDER_EEVEE", "BLENDER_EEVEE_NEXT")
#: Roles of the slot's nodes (and of the earlier design's, removed with them).
_ROLES = ("streak_over", "streak_slot", "streak_coverage", "streak_transparent",
          "streak_rlayers", "env_over")


def _node(tree, idname: str, loc, role: str = "streak_slot"):
    n = tree.nodes.new(idname)
    n[keys.ROLE] = role
    n.location = loc
    return n


def _mix(tree, blend: str, a, b, loc, role: str = "streak_slot"):
    """An RGBA Mix node (factor 1) doing ``blend`` on sockets a, b (None: unlinked, zero)."""
    n = _node(tree, "ShaderNodeMix", loc, role)
    n.data_type, n.blend_type, n.clamp_factor, n.clamp_result = "RGBA", blend, False, False
    sock = {s.identifier: s for s in n.inputs}
    sock["Factor_Float"].default_value = 1.0
    for key, src in (("A_Color", a), ("B_Color", b)):
        sock[key].default_value = (0.0, 0.0, 0.0, 0.0)
        if src is not None:
            tree.links.new(src, sock[key])
    return next(o for o in n.outputs if o.identifier == "Result_Color")


def _math(tree, op: str, a, b, loc):
    out = math_node(tree, op, a, b, loc=loc)
    out.node[keys.ROLE] = "streak_slot"
    return out


def render_layers(scene, tree, node):
    """The user's Render Layers node the haze node ``node`` hangs on, found through its links
    (renamed by the user too; haze_record.find_rlayers), or None."""
    if tree is None or node is None:
        return None
    return haze_record.find_rlayers(scene, tree, haze_record.read(scene, node), node)


def add_slot(scene, tree, node):
    """Put the streak passes of the picture layer (the haze node ``node``'s Render Layers) over
    the hazed image in ``tree``; idempotent (a slot of the earlier design is replaced).
    Returns the slot's output node."""
    over = role_node(tree, "streak_over")
    if over is not None and role_node(tree, "streak_rlayers") is None:
        ensure_transparent_link(scene)
        return over
    remove_slot(scene, tree)
    L = tree.links
    rl = render_layers(scene, tree, node)
    x0, y0 = node.location.x, node.location.y
    targets = [lk.to_socket for lk in node.outputs["Image"].links]
    for lk in list(node.outputs["Image"].links) + list(node.inputs["Image"].links) \
            + list(node.inputs["Alpha"].links):
        L.remove(lk)
    # The Transparent pass (EEVEE) enters through these two; unlinked (Cycles) they give 0.
    sep = _node(tree, "CompositorNodeSeparateColor", (x0 - 450, y0 - 300), "streak_coverage")
    sep.inputs[0].default_value = (0.0, 0.0, 0.0, 0.0)
    tr = _mix(tree, "ADD", None, None, (x0 - 450, y0 - 150), "streak_transparent")
    a_c = _math(tree, "MINIMUM", rl.outputs[AOV_ALPHA], 1.0, (x0 - 450, y0 - 450))
    keep = _math(tree, "SUBTRACT", 1.0, a_c, (x0 - 300, y0 - 450))
    x = _mix(tree, "MULTIPLY", _mix(tree, "SUBTRACT", rl.outputs["Image"], tr,
                                     (x0 - 300, y0 + 150)), keep, (x0 - 150, y0 + 150))
    ax = _math(tree, "MULTIPLY", _math(tree, "SUBTRACT", rl.outputs["Alpha"],
                                       sep.outputs["Alpha"], (x0 - 300, y0 - 600)),
               keep, (x0 - 150, y0 - 600))
    L.new(x, node.inputs["Image"])
    L.new(ax, node.inputs["Alpha"])
    rgb = _mix(tree, "ADD", _mix(tree, "ADD", node.outputs["Image"], tr, (x0 + 200, y0)),
               rl.outputs[AOV_LIGHT], (x0 + 350, y0))
    alpha = _math(tree, "ADD", _math(tree, "ADD", ax, sep.outputs["Alpha"], (x0 + 200, y0 - 300)),
                  a_c, (x0 + 350, y0 - 300))
    over = _node(tree, "CompositorNodeSetAlpha", (x0 + 500, y0), "streak_over")
    over.name = over.label = "Ambient Rain Streaks Over"
    over.inputs["Type"].default_value = "Replace Alpha"
    L.new(rgb, over.inputs["Image"])
    L.new(alpha, over.inputs["Alpha"])
    for s in targets:
        L.new(over.outputs["Image"], s)
    ensure_transparent_link(scene)
    return over


def ensure_transparent_link(scene) -> bool:
    """With an EEVEE engine, link the picture layer's Transparent pass into the slot (its
    output exists only while the engine renders it; setting the node's layer again makes it);
    True when a link was made."""
    tree = scene.compositing_node_group
    haze, sep = role_node(tree, "haze"), role_node(tree, "streak_coverage")
    tr = role_node(tree, "streak_transparent")
    if scene.render.engine not in EEVEE_ENGINES or None in (haze, sep, tr):
        return False
    rl = render_layers(scene, tree, haze)
    if rl is None:
        return False
    if "Transparent" not in rl.outputs:
        rl.layer = rl.layer
    out = rl.outputs.get("Transparent")
    a_in = next(s for s in tr.inputs if s.identifier == "A_Color")
    if out is None or (sep.inputs[0].is_linked and a_in.is_linked
                       and sep.inputs[0].links[0].from_socket == out):
        return False
    tree.links.new(out, sep.inputs[0])
    tree.links.new(out, a_in)
    return True


def remove_slot(scene, tree) -> None:
    """Take the streak slot (or the earlier design's) out of the compositor; the haze reads
    the Render Layers node again, and what the earlier design changed is restored."""
    nodes = [n for n in tree.nodes if n.get(keys.ROLE) in _ROLES] if tree is not None else []
    if not nodes:
        return
    L = tree.links
    node = role_node(tree, "haze")
    over = role_node(tree, "streak_over")
    targets = [lk.to_socket for lk in over.outputs["Image"].links] if over is not None \
        else _recorded_targets(scene, tree, node)
    legacy = {k: over[k] for k in ("prev_film_transparent", "prev_use_pass_environment")
              if over is not None and k in over}
    for n in nodes:
        tree.nodes.remove(n)
    rl = render_layers(scene, tree, node)
    for s in targets:
        if node is not None:
            L.new(node.outputs["Image"], s)
    if rl is not None:
        L.new(rl.outputs["Image"], node.inputs["Image"])
        L.new(rl.outputs["Alpha"], node.inputs["Alpha"])
    if "prev_film_transparent" in legacy:
        scene.render.film_transparent = bool(legacy["prev_film_transparent"])
    vl = scene.view_layers.get(node.get("view_layer", "")) if node is not None else None
    if vl is not None and "prev_use_pass_environment" in legacy:
        vl.use_pass_environment = bool(legacy["prev_use_pass_environment"])


def _recorded_targets(scene, tree, node) -> list:
    """With the slot's output node deleted by hand, what it fed is gone with its links: the
    user's sockets the haze's record names (those Render Layers' Image fed before set-up),
    where nothing feeds them now."""
    rec = haze_record.read(scene, node) if node is not None else None
    found = []
    for name, ident in rec["targets"] if rec is not None else ():
        n = tree.nodes.get(name)
        s = None if n is None else next((i for i in n.inputs if i.identifier == ident), None)
        if s is not None and not s.is_linked:
            found.append(s)
    return found
