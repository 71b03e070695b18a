// The centre-cracked PMMA strip of docs/validation.md "Onset against LEFM" as a mesh
// (tests/mesh.rs): 2b = 36 mm wide, 72 mm high, uniform triangles of h = 0.5 mm, all
// PD; "top" and "bottom" are the grips. The crack is the case's [[crack]].
// Remesh: gmsh -2 -format msh41 cct_strip.geo -o cct_strip.msh
SetFactory("OpenCASCADE");
DefineConstant[ h = {0.0005, Name "element size (m)"} ];
b = 0.018; H = 0.036; eps = 1e-6;
Rectangle(1) = {-b, -H, 0, 2 * b, 2 * H};
Mesh.MeshSizeMin = h;
Mesh.MeshSizeMax = h;
Mesh.MeshSizeFromCurvature = 0;
Mesh.Algorithm = 6;
Physical Surface("strip") = {1};
Physical Curve("top") = Curve In BoundingBox{-b - eps, H - eps, -1, b + eps, H + eps, 1};
Physical Curve("bottom") = Curve In BoundingBox{-b - eps, -H - eps, -1, b + eps, -H + eps, 1};
