// A coupled 3D block: a 0.6 m cube of unstructured tetrahedra of 40 mm, its centre
// 0.24 m cube ("core") the PD region, the shell around it ("shell") FEM.
// Remesh: gmsh -3 -format msh41 block_coupled_tet.geo -o block_coupled_tet.msh
SetFactory("OpenCASCADE");
Box(1) = {-0.3, -0.3, -0.3, 0.6, 0.6, 0.6};
Box(2) = {-0.12, -0.12, -0.12, 0.24, 0.24, 0.24};
BooleanFragments{ Volume{1}; Delete; }{ Volume{2}; Delete; }
eps = 1e-6;
Mesh.MeshSizeMin = 0.04;
Mesh.MeshSizeMax = 0.04;
core() = Volume In BoundingBox{-0.12 - eps, -0.12 - eps, -0.12 - eps, 0.12 + eps, 0.12 + eps, 0.12 + eps};
Physical Volume("core") = {core()};
Physical Volume("shell") = {Volume{:}};
Physical Volume("shell") -= {core()};
Physical Surface("x_min") = Surface In BoundingBox{-0.3 - eps, -1, -1, -0.3 + eps, 1, 1};
Physical Surface("x_max") = Surface In BoundingBox{0.3 - eps, -1, -1, 0.3 + eps, 1, 1};
Physical Surface("y_min") = Surface In BoundingBox{-1, -0.3 - eps, -1, 1, -0.3 + eps, 1};
Physical Surface("z_min") = Surface In BoundingBox{-1, -1, -0.3 - eps, 1, 1, -0.3 + eps};
