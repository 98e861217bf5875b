# LINEMOD benchvise (docs/method.md, "Data layouts"): class 1 of the 13-class multi-object model, BOP obj_id 2.
name: benchvise
obj_id: 2
diameter: 0.286908  # metres; evaluation uses this value (the released code recomputed it from the mesh)
symmetric: false  # true: ADD-S instead of ADD
mesh: null  # data=synthetic only: a mesh file to render; real layouts read the dataset's mesh
