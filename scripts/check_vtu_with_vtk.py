#!/usr/bin/env python3
"""Reads a pdfem ParaView series with VTK's own readers (pip install vtk) and prints
what it found. Usage: scripts/check_vtu_with_vtk.py OUT_DIR"""
import sys
import vtk

out = sys.argv[1]
pvd = vtk.vtkPVDReader() if hasattr(vtk, "vtkPVDReader") else None
import xml.etree.ElementTree as ET
files = [d.get("file") for d in ET.parse(f"{out}/series.pvd").getroot().iter("DataSet")]
for f in files:
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(f"{out}/{f}")
    r.Update()
    g = r.GetOutput()
    pd = g.GetPointData()
    names = [pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())]
    types = sorted({g.GetCellType(i) for i in range(g.GetNumberOfCells())})
    dmg = pd.GetArray("damage").GetRange()
    print(f"{f}: {g.GetNumberOfPoints()} points, {g.GetNumberOfCells()} cells of VTK types {types}, arrays {names}, damage range {dmg}")
