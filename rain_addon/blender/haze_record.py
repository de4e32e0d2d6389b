"""Where the haze node sits in a compositor tree, and putting the tree back as it was.

build_haze writes a record of what it changed into the scene (keys.HAZE_STATE): the tree it
put the haze into (an ID pointer, which follows renames and goes None when the tree is
deleted), whether the add-on made that tree, the Render Layers node and view layer it hung the
haze on, the input sockets that Render Layers' Image fed (node name, socket identifier), and the
Z pass and use_compositing flags as they were. Removal finds everything from that record and
from the links of the add-on's own node, never from the names it gave:

- the Render Layers node is the one feeding the haze node (Depth, Alpha or Image, through
  reroutes); with the haze node deleted by hand, the recorded node if it still has that name,
  else the tree's one Render Layers node of the recorded view layer;
- the sockets to reconnect are those the haze node feeds now (the user may have rewired them);
  with the haze node deleted, the recorded ones that nothing feeds now;
- the user's later edits win: a tree, world or socket the user chose or linked since stays.

What cannot be put back (the user deleted the Render Layers node, or renamed a node and then
deleted the haze) is returned as one-line messages; the record is then dropped, since nothing
of the add-on is left to undo there.
"""

from __future__ import annotations

from ..physics.errors import RainError
from . import keys

RLAYERS = "CompositorNodeRLayers"


def user_rlayers(tree, scene, layer: str | None = None) -> list:
    """The user's Render Layers nodes of ``scene`` in ``tree`` (of view layer ``layer``)."""
    return [n for n in tree.nodes if n.bl_idname == RLAYERS and n.get(keys.ROLE) is None
            and (n.scene is None or n.scene == scene) and (layer is None or n.layer == layer)]


def main_rlayers(tree, scene):
    """The Render Layers node the haze goes after: the first by name of those whose Image
    output is linked, else of all; None if the tree has none."""
    rls = user_rlayers(tree, scene)
    if not rls:
        return None
    linked = [n for n in rls if n.outputs["Image"].is_linked]
    return min(linked or rls, key=lambda n: n.name)


def write(scene, tree, own: bool, rl, vl, targets) -> None:
    """Record what build_haze is about to change (before it changes it)."""
    scene[keys.HAZE_STATE] = {
        "tree": tree, "own_tree": own, "rlayers": rl.name, "view_layer": vl.name,
        "use_pass_z": bool(vl.use_pass_z),
        "use_compositing": bool(scene.render.use_compositing),
        "targets": [[s.node.name, s.identifier] for s in targets]}


def read(scene, node=None) -> dict | None:
    """The scene's record as a dict; for a haze node from before records were kept, the values
    it carried itself; None when there is neither."""
    rec = scene.get(keys.HAZE_STATE)
    if rec is not None:
        return rec.to_dict()
    if node is None:
        return None
    return {"tree": node.id_data, "own_tree": bool(node.get("own_tree")),
            "rlayers": node.get("rlayers", ""), "view_layer": node.get("view_layer", ""),
            "use_pass_z": bool(node.get("prev_use_pass_z", False)),
            "use_compositing": bool(node.get("prev_use_compositing", True)), "targets": []}


def haze_nodes(tree, role: str = "haze") -> list:
    """The add-on's nodes of a role in ``tree`` and in the node groups nested in it (a node the
    user grouped with Ctrl+G, or duplicated), those of ``tree`` itself first."""
    found, todo, seen = [], [tree], set()
    while todo:
        t = todo.pop(0)
        if t is None or t.name in seen or t.get(keys.HAZE_VERSION) is not None:
            continue                         # the haze group's own inside is not searched
        seen.add(t.name)
        found += [n for n in t.nodes if n.get(keys.ROLE) == role]
        todo += [n.node_tree for n in t.nodes if n.bl_idname == "CompositorNodeGroup"]
    return found


def dissolve(node) -> list[str]:
    """Delete a copy of the haze node, feeding what it fed from what fed its Image (as Ctrl+X
    does); what could not be reconnected, one line."""
    tree = node.id_data
    links = node.inputs["Image"].links
    src = links[0].from_socket if links else None
    targets = [lk.to_socket for lk in node.outputs["Image"].links]
    tree.nodes.remove(node)
    if src is None and targets:
        names = sorted(f"'{s.node.name}' ({s.name})" for s in targets)
        return [f"could not reconnect {_listed(names)} in '{tree.name}': nothing fed the haze "
                "node there"]
    for s in targets:
        tree.links.new(src, s)
    return []


def _source(socket):
    """The node feeding an input socket, through reroutes; None if unlinked."""
    seen = set()
    while socket.is_linked:
        node = socket.links[0].from_node
        if node.bl_idname != "NodeReroute" or node.name in seen:
            return node
        seen.add(node.name)
        socket = node.inputs[0]
    return None


def find_rlayers(scene, tree, rec: dict, node):
    """The user's Render Layers node the haze hangs on (see the module's docstring), or None."""
    if node is not None:
        for name in ("Depth", "Alpha", "Image"):
            src = _source(node.inputs[name])
            if src is not None and src.bl_idname == RLAYERS and src.get(keys.ROLE) is None:
                return src
    rl = tree.nodes.get(rec["rlayers"])
    if rl is not None and rl.bl_idname == RLAYERS and rl.get(keys.ROLE) is None:
        return rl
    same = user_rlayers(tree, scene, rec["view_layer"])
    return same[0] if len(same) == 1 else None


def _targets(tree, rec: dict, node) -> tuple[list, list]:
    """(sockets to feed from Render Layers' Image, recorded (node, socket) names not found)."""
    if node is not None:
        return [lk.to_socket for lk in node.outputs["Image"].links
                if lk.to_node.get(keys.ROLE) is None], []
    found, missing = [], []
    for name, ident in rec["targets"]:
        n = tree.nodes.get(name)
        s = None if n is None else next((i for i in n.inputs if i.identifier == ident), None)
        if s is None:
            missing.append(f"'{name}' ({ident})")
        elif not s.is_linked:                # linked since by the user: theirs
            found.append(s)
    return found, missing


def _listed(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _holds_user_nodes(tree) -> bool:
    """Whether the add-on's own tree holds more than its Render Layers and Group Output."""
    kinds = [n.bl_idname for n in tree.nodes if n.get(keys.ROLE) is None]
    return len(kinds) > 2 or len(set(kinds)) < len(kinds) \
        or not set(kinds) <= {RLAYERS, "NodeGroupOutput"}


def put_back_tree(scene, rec: dict, tree, node) -> tuple[list[str], bool, str | None]:
    """Take the haze node out of ``tree`` and reconnect the user's sockets to Render Layers.
    Returns (what could not be put back, whether the add-on's own tree is to be deleted, the
    view layer of the Render Layers node found)."""
    rl = find_rlayers(scene, tree, rec, node)
    targets, missing = _targets(tree, rec, node)
    if node is not None:
        tree.nodes.remove(node)
    problems = []
    if rl is not None:
        for s in targets:
            tree.links.new(rl.outputs["Image"], s)
    elif targets:
        names = sorted(f"'{s.node.name}' ({s.name})" for s in targets)
        problems.append(f"could not reconnect Render Layers to {_listed(names)} in "
                        f"'{tree.name}': the Render Layers node is gone")
    if missing:
        problems.append(f"could not reconnect Render Layers to {_listed(sorted(missing))} in "
                        f"'{tree.name}': no such node (renamed or deleted)")
    drop = bool(rec["own_tree"]) and not _holds_user_nodes(tree)
    if drop and scene.compositing_node_group == tree:
        scene.compositing_node_group = None
    return problems, drop, (rl.layer if rl is not None else None)


def put_back_flags(scene, rec: dict, layer: str | None = None) -> list[str]:
    """Restore the Z pass (of view layer ``layer``, the Render Layers node's, else the recorded
    one) and use_compositing as they were before build_haze."""
    vl = scene.view_layers.get(layer or rec["view_layer"]) \
        or scene.view_layers.get(rec["view_layer"])
    problems = []
    if vl is not None:
        vl.use_pass_z = bool(rec["use_pass_z"])
    elif not rec["use_pass_z"]:
        problems.append(f"could not turn the Z pass of view layer '{rec['view_layer']}' back "
                        "off: no such view layer")
    scene.render.use_compositing = bool(rec["use_compositing"])
    return problems


def left_nodes(tree) -> list[str]:
    """The names (quoted) of the add-on's nodes in ``tree``."""
    return [] if tree is None else sorted(f"'{n.name}'" for n in tree.nodes if n.get(keys.ROLE))


def raise_left(tree, problems: list[str]) -> None:
    """Raise RainError with ``problems`` and any node of the add-on still in ``tree`` (left by a
    removal that failed half-way: what it changed is not known any more)."""
    left = left_nodes(tree)
    if left:
        what = f"node {left[0]} is" if len(left) == 1 else f"nodes {', '.join(left)} are"
        problems = problems + [f"the add-on's {what} left in '{tree.name}' without a record "
                               "of what it changed: delete by hand"]
    if problems:
        raise RainError("; ".join(problems))
