// The paper's example 1 as a coupled mesh: a 1 m square plate, its centre 0.6 m square
// ("core") the PD region, the ring around it ("layer") FEM, all unstructured
// triangles of 20 mm. Physical curves name the outer edges for sets.
// Remesh: gmsh -2 -format msh41 plate_coupled_tri.geo -o plate_coupled_tri.msh
SetFactory("OpenCASCADE");
Rectangle(1) = {-0.5, -0.5, 0, 1, 1};
Rectangle(2) = {-0.3, -0.3, 0, 0.6, 0.6};
BooleanFragments{ Surface{1}; Delete; }{ Surface{2}; Delete; }
eps = 1e-6;
Mesh.MeshSizeMin = 0.02;
Mesh.MeshSizeMax = 0.02;
Mesh.Algorithm = 6;
core() = Surface In BoundingBox{-0.3 - eps, -0.3 - eps, -1, 0.3 + eps, 0.3 + eps, 1};
all() = Surface{:};
Physical Surface("core") = {core()};
Physical Surface("layer") = {all()};
Physical Surface("layer") -= {core()};
Physical Curve("bottom") = Curve In BoundingBox{-0.5 - eps, -0.5 - eps, -1, 0.5 + eps, -0.5 + eps, 1};
Physical Curve("right") = Curve In BoundingBox{0.5 - eps, -0.5 - eps, -1, 0.5 + eps, 0.5 + eps, 1};
Physical Curve("top") = Curve In BoundingBox{-0.5 - eps, 0.5 - eps, -1, 0.5 + eps, 0.5 + eps, 1};
Physical Curve("left") = Curve In BoundingBox{-0.5 - eps, -0.5 - eps, -1, -0.5 + eps, 0.5 + eps, 1};
