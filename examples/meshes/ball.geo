// A ball of radius 10 mm, its surface triangulated at about 1 mm: the STL body of
// tests/stl.rs (a closed surface; its facets sit at most h^2/(8R) = 0.0125 mm inside
// the sphere).  gmsh ball.geo -2 -format stl -bin -o ball.stl
SetFactory("OpenCASCADE");
Sphere(1) = {0, 0, 0, 0.01};
Mesh.MeshSizeMin = 0.001;
Mesh.MeshSizeMax = 0.001;
