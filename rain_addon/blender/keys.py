"""Every custom-property key the add-on writes into a user's file, in one place.

The add-on finds what it made by these keys, never by names the user can change. The values are
stored in .blend files: changing one orphans what older files hold.
"""

#: On each data-block the add-on created (objects, meshes, materials, collections).
OWNED = "ambient_rain_owned"
#: On nodes and collections of the set-up: which part it is ("haze", "streak_over", "rain", ...).
ROLE = "ambient_rain_role"
#: On the overcast-sky world the add-on created, and the version of its node layout.
SKY_WORLD = "ambient_rain_sky"
SKY_VERSION = "ambient_rain_sky_version"
#: On the haze node group: the version of its node layout.
HAZE_VERSION = "ambient_rain_version"
#: Scene: the view exposure the user had before the sky world set its own (present while the
#: sky world's set-up is to be undone), and the name of the world it replaced ("" for none).
PREV_EXPOSURE = "ambient_rain_prev_exposure"
PREV_WORLD = "ambient_rain_prev_world"
#: Scene: what build_haze changed (its tree, the links it moved, the flags it set), kept until
#: remove_haze has put it back (blender/haze_record.py).
HAZE_STATE = "ambient_rain_haze_state"
#: Scene: the baked ambient-light map.
MAP = "ambient_rain_map"
#: Scene: the streak object, the rain-shadow map, and what build_streaks changed.
STREAKS_OBJECT = "ambient_rain_streaks_object"
RAINSHADOW = "ambient_rain_rainshadow"
STREAKS_STATE = "ambient_rain_streaks_state"
#: On the add-on's streak objects, mesh, materials and collection: the scene they were made for
#: (a Linked Copy of the scene shares them and must not delete them).
OWNER = "ambient_rain_owner"
#: On the view layer the streaks render in: the passes the add-on added and what they were.
LAYER_STATE = "ambient_rain_layer_state"
#: Light data: False when the light must not light the rain ("Lights Rain" off; absent: on).
LIGHTS_RAIN = "ambient_rain_lights_rain"
