// The DFG channel [0, 2.2] x [0, 0.41] m WITHOUT the cylinder: the obstacle (radius 0.05 m at
// (0.2, 0.2)) is penalized, not meshed. The mesh is refined in a thin band around where the
// obstacle's boundary lies (the penalty's error lives in the elements the boundary cuts), but
// it is not fitted to it. Level L (set with `-setnumber level L`) halves the band's size.
// Regenerate: gmsh -2 -format msh41 -setnumber level 1 dfg-box.geo -o dfg-box-L1.msh
If (!Exists(level))
  level = 1;
EndIf
lc_band = 0.002 * 2^(1 - level);  // within 0.003 m of the obstacle's boundary
lc_near = 0.008;                  // at 0.03 m from it
lc_wake = 0.016;
lc_far = 0.030;

Point(1) = {0, 0, 0, lc_far};
Point(2) = {2.2, 0, 0, lc_far};
Point(3) = {2.2, 0.41, 0, lc_far};
Point(4) = {0, 0.41, 0, lc_far};
Line(1) = {1, 2};
Line(2) = {2, 3};
Line(3) = {3, 4};
Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};

// Distance to the obstacle's boundary circle, sampled through points placed on it
// (they only feed the size field; they are not mesh vertices).
n_ring = 1000;
For k In {0 : n_ring - 1}
  Point(100 + k) = {0.2 + 0.05 * Cos(2 * Pi * k / n_ring), 0.2 + 0.05 * Sin(2 * Pi * k / n_ring), 0, lc_band};
EndFor
Field[1] = Distance;
Field[1].PointsList = {100 : 100 + n_ring - 1};
Field[2] = Threshold;
Field[2].InField = 1;
Field[2].SizeMin = lc_band;
Field[2].SizeMax = lc_near;
Field[2].DistMin = 0.003;
Field[2].DistMax = 0.03;
Field[3] = Threshold;
Field[3].InField = 1;
Field[3].SizeMin = lc_near;
Field[3].SizeMax = lc_far;
Field[3].DistMin = 0.03;
Field[3].DistMax = 0.25;
Field[4] = Box;
Field[4].VIn = lc_wake;
Field[4].VOut = lc_far;
Field[4].XMin = 0.1;
Field[4].XMax = 1.2;
Field[4].YMin = 0.08;
Field[4].YMax = 0.33;
Field[4].Thickness = 0.1;
Field[5] = Min;
Field[5].FieldsList = {2, 3, 4};
Background Field = 5;
Mesh.MeshSizeExtendFromBoundary = 0;
Mesh.MeshSizeFromPoints = 0;
Mesh.MeshSizeFromCurvature = 0;
Mesh.Algorithm = 6;

Physical Curve("inlet") = {4};
Physical Curve("outlet") = {2};
Physical Curve("wall") = {1, 3};
Physical Surface("fluid") = {1};
