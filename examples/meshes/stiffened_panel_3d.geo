// A stiffened deck panel in tension (examples/stiffened_panel_3d.toml): a 300 x 150 mm
// plate, 6 mm thick, with two flat-bar stiffeners (6 x 40 mm) on its top at y = ±50 mm
// along the load, and a circular cutout of 20 mm radius between them. "pd" is the
// plate's 60 x 60 mm square around the cutout, meshed with tetrahedra of h = 2 mm (the
// horizon is 3h); "fem" is the rest, graded out to 12 mm. The ends x = ±150 mm of
// plate and stiffeners are the grips "left" and "right".
// Remesh: gmsh -3 -format msh41 stiffened_panel_3d.geo -o stiffened_panel_3d.msh
SetFactory("OpenCASCADE");
DefineConstant[ h = {0.002, Name "PD element size (m)"} ];
L = 0.3; W = 0.15; t = 0.006; hs = 0.04; ts = 0.006; ys = 0.05; R = 0.02; a = 0.03; b = 0.044;
H = 0.012; eps = 1e-6;
Box(1) = {-L / 2, -W / 2, 0, L, W, t};
Box(2) = {-L / 2, ys - ts / 2, t, L, ts, hs};
Box(3) = {-L / 2, -ys - ts / 2, t, L, ts, hs};
Cylinder(4) = {0, 0, -t, 0, 0, 3 * t, R};
Box(5) = {-a, -b, 0, 2 * a, 2 * b, t};
BooleanDifference(6) = { Volume{1}; Delete; }{ Volume{4}; };
BooleanDifference(7) = { Volume{5}; Delete; }{ Volume{4}; Delete; };
BooleanFragments{ Volume{6, 7, 2, 3}; Delete; }{}
Coherence;
pdV() = Volume In BoundingBox{-a - eps, -b - eps, -eps, a + eps, b + eps, t + eps};
Field[1] = Box;
Field[1].VIn = h;
Field[1].VOut = H;
Field[1].XMin = -a - 2 * h; Field[1].XMax = a + 2 * h;
Field[1].YMin = -b - 2 * h; Field[1].YMax = b + 2 * h;
Field[1].ZMin = -1; Field[1].ZMax = 1;
Field[1].Thickness = 0.03;
Background Field = 1;
Mesh.MeshSizeExtendFromBoundary = 0;
Mesh.MeshSizeFromPoints = 0;
Mesh.MeshSizeFromCurvature = 0;
Physical Volume("pd") = {pdV()};
Physical Volume("fem") = {Volume{:}};
Physical Volume("fem") -= {pdV()};
Physical Surface("left") = Surface In BoundingBox{-L / 2 - eps, -W, -1, -L / 2 + eps, W, 1};
Physical Surface("right") = Surface In BoundingBox{L / 2 - eps, -W, -1, L / 2 + eps, W, 1};
Physical Surface("cutout") = Surface In BoundingBox{-R - eps, -R - eps, -eps, R + eps, R + eps, t + eps};
