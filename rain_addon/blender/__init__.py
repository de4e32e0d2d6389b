"""bpy glue of the add-on: reading the scene, writing nodes and geometry. No physics here."""
