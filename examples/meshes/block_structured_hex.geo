// A structured mesh of 14 x 14 x 14 cubic hexahedra whose nodes are the cell centres
// of a 0.3 m cube's lattice at a spacing of 20 mm (from 0.01 to 0.29 m): tests/mesh.rs
// runs the same model on both and compares them node by node.
// Remesh: gmsh -3 -format msh41 block_structured_hex.geo -o ../../tests/data/block_structured_hex.msh
SetFactory("OpenCASCADE");
Box(1) = {0.01, 0.01, 0.01, 0.28, 0.28, 0.28};
Transfinite Curve{:} = 15;
Transfinite Surface{:};
Recombine Surface{:};
Transfinite Volume{1};
Recombine Volume{1};
Physical Volume("block") = {1};
Physical Surface("x_min") = {1};
Physical Surface("x_max") = {2};
Physical Surface("y_min") = {3};
Physical Surface("y_max") = {4};
Physical Surface("z_min") = {5};
Physical Surface("z_max") = {6};
