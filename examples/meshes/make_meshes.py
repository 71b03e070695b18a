"""Remeshes the meshes of examples/meshes from their .geo sources (pip install gmsh):
python3 make_meshes.py, run in this folder."""
import gmsh, sys
def mk(geo, dim, out, binary=False, order=1, numbers={}):
    gmsh.initialize(); gmsh.option.setNumber("General.Terminal", 0)
    for k, v in numbers.items(): gmsh.onelab.setNumber(k, [v])
    gmsh.open(geo); gmsh.model.mesh.generate(dim)
    if order > 1: gmsh.model.mesh.setOrder(order)
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    gmsh.option.setNumber("Mesh.Binary", 1 if binary else 0)
    gmsh.write(out); gmsh.finalize()
mk("plate_tri.geo", 2, "plate_tri.msh")
mk("plate_tri.geo", 2, "plate_tri_binary.msh", binary=True)
mk("plate_quad.geo", 2, "plate_quad.msh")
mk("hole_strip_quarter.geo", 2, "hole_strip_quarter.msh")
mk("block_tet.geo", 3, "block_tet.msh")
mk("block_tet.geo", 3, "block_tet_binary.msh", binary=True)
mk("block_hex.geo", 3, "block_hex.msh")
mk("plate_tri.geo", 2, "../../tests/data/plate_tri6.msh", order=2)
mk("plate_coupled_tri.geo", 2, "plate_coupled_tri.msh")
mk("block_coupled_tet.geo", 3, "block_coupled_tet.msh")
mk("hole_strip_coupled.geo", 2, "hole_strip_coupled.msh")
mk("hole_plate_coupled.geo", 2, "hole_plate_coupled.msh")
mk("stiffened_panel_3d.geo", 3, "stiffened_panel_3d.msh")
mk("hole_plate_coupled.geo", 2, "hole_plate_coupled_1mm.msh", numbers={"element size (m)": 0.001})
# The STL body of tests/stl.rs: the surface only, binary STL.
gmsh.initialize(); gmsh.option.setNumber("General.Terminal", 0)
gmsh.open("ball.geo"); gmsh.model.mesh.generate(2)
gmsh.option.setNumber("Mesh.Binary", 1); gmsh.write("ball.stl"); gmsh.finalize()
