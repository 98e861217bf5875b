# Any object of a dataset, without writing a file for it:
#   python train.py object=custom object.name=myobj data=linemod data.root=/data/LINEMOD
#   python train.py object=custom object.name=myobj object.obj_id=3 data=bop data.root=/data/mybop
# The mesh gives the diameter unless object.diameter is set (metres).
name: ???  # the object's folder name (LINEMOD layout) or any name (BOP layout, with obj_id)
obj_id: 0  # BOP obj_id (required for the BOP layout)
diameter: null
symmetric: false
mesh: null  # data=synthetic only: a mesh file (PLY/OBJ/STL) to render; real layouts read the dataset's mesh
