// A structured mesh of 49 x 49 square quadrilaterals whose nodes are the cell centres
// of the lattice of examples/plate_tension.toml at a spacing of 20 mm (the 1 m plate's
// lattice points run from -0.49 to 0.49 m): tests/mesh.rs runs the same model on both
// and compares them node by node.
// Remesh: gmsh -2 -format msh41 plate_structured_quad.geo -o ../../tests/data/plate_structured_quad.msh
SetFactory("OpenCASCADE");
Rectangle(1) = {-0.49, -0.49, 0, 0.98, 0.98};
Transfinite Curve{1, 2, 3, 4} = 50;
Transfinite Surface{1};
Recombine Surface{1};
Physical Surface("plate") = {1};
Physical Curve("bottom") = {1};
Physical Curve("right") = {2};
Physical Curve("top") = {3};
Physical Curve("left") = {4};
