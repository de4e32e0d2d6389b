"""The N-panel, its operators and menus: thin, over api.py."""

from __future__ import annotations

import functools

from ..physics.errors import RainError


def reports_errors(method):
    """Operator method wrapper: a RainError (or a file error) is reported in one line and
    cancels the operator, after the operator's own ``_cancel(context)`` clean-up if it has one."""
    def call(self, context, *args):
        try:
            return method(self, context, *args)
        except (RainError, OSError) as e:
            cancel = getattr(self, "_cancel", None)
            if cancel is not None:
                cancel(context)
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}

    # Blender checks the argument count of execute (2) and invoke/modal (3): no *args here.
    if method.__code__.co_argcount == 3:
        def run(self, context, event):
            return call(self, context, event)
    else:
        def run(self, context):
            return call(self, context)
    return functools.wraps(method)(run)
