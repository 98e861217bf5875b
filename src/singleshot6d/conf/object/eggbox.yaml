# LINEMOD eggbox (docs/method.md, "Data layouts"): class 7 of the 13-class multi-object model, BOP obj_id 10.
name: eggbox
obj_id: 10
diameter: 0.176364  # metres; evaluation uses this value (the released code recomputed it from the mesh)
symmetric: true  # true: ADD-S instead of ADD
mesh: null  # data=synthetic only: a mesh file to render; real layouts read the dataset's mesh
