// DFG "flow around a cylinder" geometry (Schäfer & Turek 1996), body-fitted:
// the channel [0, 2.2] x [0, 0.41] m minus the disk of radius 0.05 m centred at (0.2, 0.2).
// Level L (set with `-setnumber level L`) divides every mesh size by sqrt(2) per level.
// Regenerate: gmsh -2 -format msh41 -setnumber level 1 dfg.geo -o dfg-L1.msh
If (!Exists(level))
  level = 1;
EndIf
scale = 2^((1 - level) / 2);
lc_cyl = 0.0033 * scale;   // on the cylinder (about 95 segments at level 1)
lc_wake = 0.012 * scale;   // in the wake box
lc_far = 0.030 * scale;    // far field

Point(1) = {0, 0, 0, lc_far};
Point(2) = {2.2, 0, 0, lc_far};
Point(3) = {2.2, 0.41, 0, lc_far};
Point(4) = {0, 0.41, 0, lc_far};
Point(5) = {0.2, 0.2, 0, lc_cyl};
Point(6) = {0.25, 0.2, 0, lc_cyl};
Point(7) = {0.2, 0.25, 0, lc_cyl};
Point(8) = {0.15, 0.2, 0, lc_cyl};
Point(9) = {0.2, 0.15, 0, lc_cyl};
Line(1) = {1, 2};
Line(2) = {2, 3};
Line(3) = {3, 4};
Line(4) = {4, 1};
Circle(5) = {6, 5, 7};
Circle(6) = {7, 5, 8};
Circle(7) = {8, 5, 9};
Circle(8) = {9, 5, 6};
Curve Loop(1) = {1, 2, 3, 4};
Curve Loop(2) = {5, 6, 7, 8};
Plane Surface(1) = {1, 2};

Field[1] = Distance;
Field[1].CurvesList = {5, 6, 7, 8};
Field[1].NumPointsPerCurve = 400;
Field[2] = Threshold;
Field[2].InField = 1;
Field[2].SizeMin = lc_cyl;
Field[2].SizeMax = lc_far;
Field[2].DistMin = 0.0;
Field[2].DistMax = 0.25;
Field[3] = Box;
Field[3].VIn = lc_wake;
Field[3].VOut = lc_far;
Field[3].XMin = 0.1;
Field[3].XMax = 1.2;
Field[3].YMin = 0.08;
Field[3].YMax = 0.33;
Field[3].Thickness = 0.1;
Field[4] = Min;
Field[4].FieldsList = {2, 3};
Background Field = 4;
Mesh.MeshSizeExtendFromBoundary = 0;
Mesh.MeshSizeFromPoints = 0;
Mesh.MeshSizeFromCurvature = 0;
Mesh.Algorithm = 6;

Physical Curve("inlet") = {4};
Physical Curve("outlet") = {2};
Physical Curve("wall") = {1, 3};
Physical Curve("cylinder") = {5, 6, 7, 8};
Physical Surface("fluid") = {1};
