// A quarter of a long strip with a central circular hole, d/W = 0.2 (Howland 1930):
// width W = 50 mm, hole diameter d = 10 mm, length 4W; the quarter x >= 0, y >= 0,
// with symmetry lines "sym_x" (x = 0) and "sym_y" (y = 0). The mesh is refined at the
// hole, where the stress concentration is measured.
// Remesh: gmsh -2 -format msh41 hole_strip_quarter.geo -o hole_strip_quarter.msh
SetFactory("OpenCASCADE");
W = 0.05; R = 0.005; L = 4 * W; eps = 1e-6;  // OpenCASCADE pads bounding boxes by about 1e-7
Rectangle(1) = {0, 0, 0, L / 2, W / 2};
Disk(2) = {0, 0, 0, R};
BooleanDifference(3) = { Surface{1}; Delete; }{ Surface{2}; Delete; };
hole() = Curve In BoundingBox{-eps, -eps, -1, R + eps, R + eps, 1};
Field[1] = Distance;
Field[1].CurvesList = {hole()};
Field[1].Sampling = 200;
Field[2] = Threshold;
Field[2].InField = 1;
Field[2].SizeMin = R / 60;
Field[2].SizeMax = W / 25;
Field[2].DistMin = 0;
Field[2].DistMax = 3 * R;
Background Field = 2;
Mesh.MeshSizeExtendFromBoundary = 0;
Mesh.MeshSizeFromPoints = 0;
Mesh.MeshSizeFromCurvature = 0;
Mesh.Algorithm = 6;
Physical Surface("strip") = {3};
Physical Curve("hole") = {hole()};
Physical Curve("sym_x") = Curve In BoundingBox{-eps, R - eps, -1, eps, W / 2 + eps, 1};
Physical Curve("sym_y") = Curve In BoundingBox{R - eps, -eps, -1, L / 2 + eps, eps, 1};
Physical Curve("end") = Curve In BoundingBox{L / 2 - eps, -eps, -1, L / 2 + eps, W / 2 + eps, 1};
Physical Curve("edge") = Curve In BoundingBox{-eps, W / 2 - eps, -1, L / 2 + eps, W / 2 + eps, 1};
