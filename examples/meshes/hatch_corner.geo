// A deck strip beside a hatch (examples/hatch_corner.toml): a quarter of a 400 x 200 mm
// plate with a 120 x 80 mm hatch opening whose corners are rounded to R = 10 mm, cut
// on its two planes of symmetry (x = 0 and y = 0). The corner at (60, 40) mm is the
// only one in this quarter. "pd" is a box around the corner and above it, where the
// crack from the corner's stress peak may run to the deck's edge at y = 100 mm, meshed
// at h = 1 mm; "fem" the rest, growing to H = 5 mm. The two share their nodes.
// Remesh: gmsh -2 -format msh41 hatch_corner.geo -o hatch_corner.msh
SetFactory("OpenCASCADE");
DefineConstant[ h = {0.001, Name "element size (m)"} ];
H = 0.005; eps = 1e-6;
a = 0.2; b = 0.1;            // the quarter plate (m)
l = 0.06; w = 0.04; R = 0.01; // the hatch's half length, half width, corner radius
x0 = 0.042; y0 = 0.026; x1 = 0.085; // the PD box, up to the edge y = b
Rectangle(1) = {0, 0, 0, a, b};
Rectangle(2) = {-l, -w, 0, 2 * l, 2 * w, R};
BooleanDifference(10) = { Surface{1}; Delete; }{ Surface{2}; Delete; };
Rectangle(3) = {x0, y0, 0, x1 - x0, b - y0};
pd() = BooleanIntersection{ Surface{10}; }{ Surface{3}; };
fem() = BooleanDifference{ Surface{10}; Delete; }{ Surface{3}; Delete; };
Coherence;
Field[1] = Box;
Field[1].VIn = h; Field[1].VOut = H;
Field[1].XMin = x0; Field[1].XMax = x1; Field[1].YMin = y0; Field[1].YMax = b;
Field[1].ZMin = -1; Field[1].ZMax = 1;
Field[1].Thickness = 0.02;
Background Field = 1;
Mesh.MeshSizeExtendFromBoundary = 0;
Mesh.MeshSizeFromPoints = 0;
Mesh.MeshSizeFromCurvature = 0;
Mesh.Algorithm = 6;
inner() = Surface In BoundingBox{x0 - eps, y0 - eps, -1, x1 + eps, b + eps, 1};
Physical Surface("pd") = {inner()};
Physical Surface("fem") = {Surface{:}};
Physical Surface("fem") -= {inner()};
Physical Curve("right") = Curve In BoundingBox{a - eps, -eps, -1, a + eps, b + eps, 1};
Physical Curve("sym_x") = Curve In BoundingBox{-eps, w - eps, -1, eps, b + eps, 1};
Physical Curve("sym_y") = Curve In BoundingBox{l - eps, -eps, -1, a + eps, eps, 1};
Physical Curve("hatch") = Curve In BoundingBox{-eps, -eps, -1, l + eps, w + eps, 1};
Physical Curve("hatch") -= Curve In BoundingBox{-eps, -eps, -1, a + eps, eps, 1};
Physical Curve("hatch") -= Curve In BoundingBox{-eps, -eps, -1, eps, b + eps, 1};
