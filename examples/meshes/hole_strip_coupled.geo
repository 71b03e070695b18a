// The strip of hole_strip_quarter.geo whole (width W = 50 mm, hole d = 10 mm, length
// 4W), with a ring of PD around the hole: "ring" (R < r < R + 3 mm, uniform triangles
// of R/20) is the PD region, "strip" the FEM around it, graded out to W/25.
// Remesh: gmsh -2 -format msh41 hole_strip_coupled.geo -o hole_strip_coupled.msh
SetFactory("OpenCASCADE");
W = 0.05; R = 0.005; L = 4 * W; eps = 1e-6; h = R / 20; ring = 0.003;
Rectangle(1) = {-L / 2, -W / 2, 0, L, W};
Disk(2) = {0, 0, 0, R};
Disk(3) = {0, 0, 0, R + ring};
BooleanDifference(4) = { Surface{1}; Delete; }{ Surface{3}; };
BooleanDifference(5) = { Surface{3}; Delete; }{ Surface{2}; Delete; };
Coherence;
Field[1] = Distance;
Field[1].CurvesList = {Curve In BoundingBox{-R - ring - eps, -R - ring - eps, -1, R + ring + eps, R + ring + eps, 1}};
Field[1].Sampling = 400;
Field[2] = Threshold;
Field[2].InField = 1;
Field[2].SizeMin = h;
Field[2].SizeMax = W / 25;
Field[2].DistMin = 0.002;
Field[2].DistMax = 0.02;
Background Field = 2;
Mesh.MeshSizeExtendFromBoundary = 0;
Mesh.MeshSizeFromPoints = 0;
Mesh.MeshSizeFromCurvature = 0;
Mesh.Algorithm = 6;
ringS() = Surface In BoundingBox{-R - ring - eps, -R - ring - eps, -1, R + ring + eps, R + ring + eps, 1};
Physical Surface("ring") = {ringS()};
Physical Surface("strip") = {Surface{:}};
Physical Surface("strip") -= {ringS()};
Physical Curve("left") = Curve In BoundingBox{-L / 2 - eps, -W / 2 - eps, -1, -L / 2 + eps, W / 2 + eps, 1};
Physical Curve("right") = Curve In BoundingBox{L / 2 - eps, -W / 2 - eps, -1, L / 2 + eps, W / 2 + eps, 1};
Physical Curve("hole") = Curve In BoundingBox{-R - eps, -R - eps, -1, R + eps, R + eps, 1};
