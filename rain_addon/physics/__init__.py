"""Pure-numpy physics of the method: no bpy here, every function has units and a source."""
