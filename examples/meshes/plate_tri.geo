// The paper's example 1 outline: a 1 m square plate centred on the origin, meshed
// with unstructured 3-node triangles. Physical groups name the edges for sets.
// Remesh: gmsh -2 -format msh41 plate_tri.geo -o plate_tri.msh
SetFactory("OpenCASCADE");
Rectangle(1) = {-0.5, -0.5, 0, 1, 1};
Mesh.MeshSizeMin = 0.08;
Mesh.MeshSizeMax = 0.08;
Mesh.Algorithm = 6;  // Frontal-Delaunay: no preferred directions
Physical Surface("plate") = {1};
Physical Curve("bottom") = {1};
Physical Curve("right") = {2};
Physical Curve("top") = {3};
Physical Curve("left") = {4};
