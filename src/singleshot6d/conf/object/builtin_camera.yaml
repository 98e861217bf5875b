# The built-in synthetic object "camera" (singleshot6d.data.meshes.BUILTIN_OBJECTS): rendered by data=synthetic.
name: camera
obj_id: 0
diameter: null  # metres; null: computed from the mesh
symmetric: false
mesh: null  # null: the built-in mesh of this name
