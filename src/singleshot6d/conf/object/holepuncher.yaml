# LINEMOD holepuncher (docs/method.md, "Data layouts"): class 9 of the 13-class multi-object model, BOP obj_id 12.
name: holepuncher
obj_id: 12
diameter: 0.162  # metres; evaluation uses this value (the released code recomputed it from the mesh)
symmetric: false  # true: ADD-S instead of ADD
mesh: null  # data=synthetic only: a mesh file to render; real layouts read the dataset's mesh
