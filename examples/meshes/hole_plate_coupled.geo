// The paper's example 3 (examples/hole_plate_implicit.toml) as one mesh: a 50 mm square
// plate with a 5 mm hole, uniform triangles of h = 0.5 mm (the lattice's spacing).
// "plate" (inside 25 mm − 3h of the centre) is the PD region; "frame", the outer 3h
// (one horizon), is FEM, as the lattice's fem.layer = 3.
// Remesh: gmsh -2 -format msh41 hole_plate_coupled.geo -o hole_plate_coupled.msh
// The 1 mm twin (tests): add -setnumber h 0.001 and write hole_plate_coupled_1mm.msh.
SetFactory("OpenCASCADE");
DefineConstant[ h = {0.0005, Name "element size (m)"} ];
a = 0.025; R = 0.005; f = 3 * h; eps = 1e-6;
Rectangle(1) = {-a, -a, 0, 2 * a, 2 * a};
Rectangle(2) = {-a + f, -a + f, 0, 2 * (a - f), 2 * (a - f)};
Disk(3) = {0, 0, 0, R};
BooleanDifference(4) = { Surface{1}; Delete; }{ Surface{2}; };
BooleanDifference(5) = { Surface{2}; Delete; }{ Surface{3}; Delete; };
Coherence;
Mesh.MeshSizeMin = h;
Mesh.MeshSizeMax = h;
Mesh.MeshSizeFromCurvature = 0;
Mesh.Algorithm = 6;
inner() = Surface In BoundingBox{-a + f - eps, -a + f - eps, -1, a - f + eps, a - f + eps, 1};
Physical Surface("plate") = {inner()};
Physical Surface("frame") = {Surface{:}};
Physical Surface("frame") -= {inner()};
Physical Curve("top") = Curve In BoundingBox{-a - eps, a - eps, -1, a + eps, a + eps, 1};
Physical Curve("bottom") = Curve In BoundingBox{-a - eps, -a - eps, -1, a + eps, -a + eps, 1};
Physical Curve("hole") = Curve In BoundingBox{-R - eps, -R - eps, -1, R + eps, R + eps, 1};
