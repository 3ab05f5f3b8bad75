#!/usr/bin/python3
"""Makes the surfaces of the liver demo (client/demo/liver-*.off) from
CGAL's segmented CT volume liver.inr.gz (Debian libcgal-demo,
/usr/share/doc/libcgal-dev/data.tar.gz, member data/images/liver.inr.gz,
CC0 like the rest of CGAL's data: client/demo/README).

The volume is a label map (438 x 353 x 165 voxels of 0.617 x 0.617 x
1.333 mm, uint8): 255 the liver, 85 a structure enclosed by it (a lesion),
127 a structure below it. Each label becomes one closed surface with VTK,
the pipeline clinical viewers use: vtkDiscreteFlyingEdges3D (the label's
boundary), vtkWindowedSincPolyDataFilter (removes the voxel staircase
without shrinking), vtkQuadricDecimation (to a size fit for a demo). The
OFF files are written in millimetres, in the volume's voxel frame (x, y,
z = column, row, slice times the spacing). Run once; the results are
committed, so nothing here runs at build or test time.

usage: make-liver-demo.py [data.tar.gz] [OUTDIR]   (Debian: python3-vtk9)"""

import gzip
import io
import os
import sys
import tarfile

import numpy as np
import vtk
from vtk.util import numpy_support

TAR = sys.argv[1] if len(sys.argv) > 1 else "/usr/share/doc/libcgal-dev/data.tar.gz"
OUT = sys.argv[2] if len(sys.argv) > 2 else os.path.dirname(os.path.abspath(__file__))
# label: (file, triangles to keep)
LABELS = {255: ("liver-liver.off", 24000), 85: ("liver-lesion.off", 3000), 127: ("liver-below.off", 8000)}


def read_inr(data):
    """INRIA image: a 256-byte (or longer, 256-multiple) text header
    ending in '##}', then the voxels, x fastest."""
    end = data.index(b"##}") + 4
    hdr = dict(line.split("=", 1) for line in data[:end].decode().splitlines() if "=" in line)
    nx, ny, nz = int(hdr["XDIM"]), int(hdr["YDIM"]), int(hdr["ZDIM"])
    assert hdr["TYPE"] == "unsigned fixed" and hdr["PIXSIZE"].startswith("8"), hdr
    vox = np.frombuffer(data[end:end + nx * ny * nz], dtype=np.uint8)
    return vox, (nx, ny, nz), (float(hdr["VX"]), float(hdr["VY"]), float(hdr["VZ"]))


def surface(image, label, triangles):
    fe = vtk.vtkDiscreteFlyingEdges3D()
    fe.SetInputData(image)
    fe.SetValue(0, label)
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    smooth = vtk.vtkWindowedSincPolyDataFilter()
    smooth.SetInputConnection(fe.GetOutputPort())
    smooth.SetNumberOfIterations(60)
    smooth.SetPassBand(0.002)
    smooth.NormalizeCoordinatesOn()
    smooth.BoundarySmoothingOff()
    smooth.FeatureEdgeSmoothingOff()
    smooth.NonManifoldSmoothingOn()
    smooth.Update()
    n = smooth.GetOutput().GetNumberOfPolys()
    dec = vtk.vtkQuadricDecimation()
    dec.SetInputConnection(smooth.GetOutputPort())
    dec.SetTargetReduction(max(0.0, 1.0 - triangles / n))
    dec.VolumePreservationOn()
    clean = vtk.vtkCleanPolyData()
    clean.SetInputConnection(dec.GetOutputPort())
    clean.Update()
    return n, clean.GetOutput()


def write_off(path, poly):
    pts = numpy_support.vtk_to_numpy(poly.GetPoints().GetData())
    cells = numpy_support.vtk_to_numpy(poly.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write("OFF\n%d %d 0\n" % (len(pts), len(cells)))
        for p in pts:
            f.write("%.4f %.4f %.4f\n" % tuple(p))
        for c in cells:
            f.write("3 %d %d %d\n" % tuple(c))
    os.replace(tmp, path)
    return len(pts), len(cells)


def main():
    with tarfile.open(TAR) as t:
        data = gzip.decompress(t.extractfile("data/images/liver.inr.gz").read())
    vox, dims, spacing = read_inr(data)
    image = vtk.vtkImageData()
    image.SetDimensions(*dims)
    image.SetSpacing(*spacing)
    image.GetPointData().SetScalars(numpy_support.numpy_to_vtk(vox, deep=True, array_type=vtk.VTK_UNSIGNED_CHAR))
    for label, (name, triangles) in LABELS.items():
        n, poly = surface(image, label, triangles)
        v, f = write_off(os.path.join(OUT, name), poly)
        print("%s: label %d, %d triangles extracted, %d vertices %d triangles written" % (name, label, n, v, f))


main()
