# LINEMOD glue (docs/method.md, "Data layouts"): class 8 of the 13-class multi-object model, BOP obj_id 11.
name: glue
obj_id: 11
diameter: 0.176  # metres; evaluation uses this value (the released code recomputed it from the mesh)
symmetric: true  # true: ADD-S instead of ADD
mesh: null  # data=synthetic only: a mesh file to render; real layouts read the dataset's mesh
