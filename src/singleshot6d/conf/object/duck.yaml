# LINEMOD duck (docs/method.md, "Data layouts"): class 6 of the 13-class multi-object model, BOP obj_id 9.
name: duck
obj_id: 9
diameter: 0.109  # metres; evaluation uses this value (the released code recomputed it from the mesh)
symmetric: false  # true: ADD-S instead of ADD
mesh: null  # data=synthetic only: a mesh file to render; real layouts read the dataset's mesh
