// A 1 m cube centred on the origin, meshed with unstructured 4-node tetrahedra.
// Remesh: gmsh -3 -format msh41 block_tet.geo -o block_tet.msh
SetFactory("OpenCASCADE");
eps = 1e-6;  // OpenCASCADE pads bounding boxes by about 1e-7
Box(1) = {-0.5, -0.5, -0.5, 1, 1, 1};
Mesh.MeshSizeMin = 0.2;
Mesh.MeshSizeMax = 0.2;
Physical Volume("block") = {1};
Physical Surface("x_min") = Surface In BoundingBox{-0.5 - eps, -1, -1, -0.5 + eps, 1, 1};
Physical Surface("x_max") = Surface In BoundingBox{0.5 - eps, -1, -1, 0.5 + eps, 1, 1};
Physical Surface("y_min") = Surface In BoundingBox{-1, -0.5 - eps, -1, 1, -0.5 + eps, 1};
Physical Surface("z_min") = Surface In BoundingBox{-1, -1, -0.5 - eps, 1, 1, -0.5 + eps};
Physical Point("origin_corner") = Point In BoundingBox{-0.5 - eps, -0.5 - eps, -0.5 - eps, -0.5 + eps, -0.5 + eps, -0.5 + eps};
