// A 1 m cube centred on the origin, a structured 5 x 5 x 5 mesh of 8-node hexahedra.
// Remesh: gmsh -3 -format msh41 block_hex.geo -o block_hex.msh
SetFactory("OpenCASCADE");
eps = 1e-6;  // OpenCASCADE pads bounding boxes by about 1e-7
Box(1) = {-0.5, -0.5, -0.5, 1, 1, 1};
Transfinite Curve{:} = 6;
Transfinite Surface{:};
Recombine Surface{:};
Transfinite Volume{1};
Physical Volume("block") = {1};
Physical Surface("x_min") = Surface In BoundingBox{-0.5 - eps, -1, -1, -0.5 + eps, 1, 1};
Physical Surface("x_max") = Surface In BoundingBox{0.5 - eps, -1, -1, 0.5 + eps, 1, 1};
Physical Surface("y_min") = Surface In BoundingBox{-1, -0.5 - eps, -1, 1, -0.5 + eps, 1};
Physical Surface("z_min") = Surface In BoundingBox{-1, -1, -0.5 - eps, 1, 1, -0.5 + eps};
