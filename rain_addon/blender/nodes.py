"""Small helpers for building node trees (compositor groups, world shaders)."""

from __future__ import annotations

from . import keys


def math_node(tree, op: str, a, b=None, c=None, loc=(0, 0)):
    """A ShaderNodeMath doing ``op`` on inputs that are sockets (linked) or numbers (set);
    returns its output socket."""
    n = tree.nodes.new("ShaderNodeMath")
    n.operation = op
    n.location = loc
    for i, v in enumerate((a, b, c)):
        if v is None:
            continue
        if isinstance(v, (int, float)):
            n.inputs[i].default_value = float(v)
        else:
            tree.links.new(v, n.inputs[i])
    return n.outputs[0]


def role_node(tree, role: str):
    """The add-on's node of a role (keys.ROLE) in a tree, or None."""
    if tree is None:
        return None
    return next((n for n in tree.nodes if n.get(keys.ROLE) == role), None)
