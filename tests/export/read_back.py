#!/usr/bin/env python3
"""Reads truscal's exports back with the other side's readers and prints each transform as a 4x4
matrix in the calibration's convention (rows, mm), as JSON:

- ros2: the launch XML parsed with xml.etree; each static_transform_publisher's arguments read
  as tf2_ros reads them (--x --y --z in metres, --qx --qy --qz --qw), parent -> child;
- slicer: each .tfm read with SimpleITK (PyPI `simpleitk`, ITK's own reader), turned from ITK's
  LPS resampling transform to Slicer's RAS "to parent" matrix: F * inverse(M) * F,
  F = diag(-1, -1, 1);
- plus: the CoordinateDefinitions XML's Matrix attributes (16 numbers, row by row).

Usage: read_back.py LAUNCH.xml SLICER_DIR PLUS.xml
"""

import json
import os
import sys
import xml.etree.ElementTree as ET

import SimpleITK as sitk


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def from_tq(t, q):
    x, y, z, w = q
    r = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    return [r[0] + [t[0]], r[1] + [t[1]], r[2] + [t[2]], [0.0, 0.0, 0.0, 1.0]]


def inverse_rigid_or_affine(m):
    # general 4x4 affine inverse: [A t] -> [A^-1, -A^-1 t]
    a = [row[:3] for row in m[:3]]
    det = (a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
           - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
           + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]))
    inv = [[(a[(j + 1) % 3][(i + 1) % 3] * a[(j + 2) % 3][(i + 2) % 3]
             - a[(j + 1) % 3][(i + 2) % 3] * a[(j + 2) % 3][(i + 1) % 3]) / det for j in range(3)]
           for i in range(3)]
    t = [m[i][3] for i in range(3)]
    ti = [-sum(inv[i][k] * t[k] for k in range(3)) for i in range(3)]
    return [inv[0] + [ti[0]], inv[1] + [ti[1]], inv[2] + [ti[2]], [0.0, 0.0, 0.0, 1.0]]


def ros2(path):
    out = {}
    for node in ET.parse(path).getroot().iter("node"):
        if node.get("exec") != "static_transform_publisher" or node.get("pkg") != "tf2_ros":
            continue
        args = node.get("args").split()
        kv = {args[i]: args[i + 1] for i in range(0, len(args), 2)}
        t = [float(kv[k]) * 1000.0 for k in ("--x", "--y", "--z")]
        q = [float(kv[k]) for k in ("--qx", "--qy", "--qz", "--qw")]
        out[kv["--frame-id"] + "->" + kv["--child-frame-id"]] = from_tq(t, q)
    return out


def slicer(folder):
    f = [[-1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
    out = {}
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".tfm"):
            continue
        tr = sitk.ReadTransform(os.path.join(folder, name))
        aff = sitk.AffineTransform(tr)
        a = aff.GetMatrix()
        t = aff.GetTranslation()
        c = aff.GetCenter()
        m = [[a[3 * i + j] for j in range(3)] for i in range(3)]
        off = [t[i] + c[i] - sum(m[i][j] * c[j] for j in range(3)) for i in range(3)]
        itk = [m[0] + [off[0]], m[1] + [off[1]], m[2] + [off[2]], [0.0, 0.0, 0.0, 1.0]]
        out[name[:-4]] = matmul(matmul(f, inverse_rigid_or_affine(itk)), f)
    return out


def plus(path):
    out = {}
    for tr in ET.parse(path).getroot().iter("Transform"):
        v = [float(x) for x in tr.get("Matrix").split()]
        out[tr.get("From") + "To" + tr.get("To")] = {
            "matrix": [v[0:4], v[4:8], v[8:12], v[12:16]],
            "error": float(tr.get("Error")) if tr.get("Error") else None,
        }
    return out


print(json.dumps({"ros2": ros2(sys.argv[1]), "slicer": slicer(sys.argv[2]), "plus": plus(sys.argv[3])}))
