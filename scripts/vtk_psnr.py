#!/usr/bin/env python3
"""The median PSNR (brickray's: 8-bit sRGB RGB channels of the PNGs, peak 255) of the frames
frame_NNN.png of IMAGES against those of REFERENCE, over the first FRAMES frames both have.

    vtk_psnr.py REFERENCE_DIR IMAGES_DIR FRAMES

Prints the median in dB with two decimals (99 for equal frames). Reads PNGs with VTK's reader
(scripts/bench_vs_vtk.sh already has python3-vtk9); bench_vs_vtk.sh's table imports rgb and psnr."""
import math
import os
import statistics
import sys

import numpy as np
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkIOImage import vtkPNGReader


def rgb(path):
    r = vtkPNGReader()
    r.SetFileName(path)
    r.Update()
    img = r.GetOutput()
    w, h, _ = img.GetDimensions()
    a = vtk_to_numpy(img.GetPointData().GetScalars()).reshape(h, w, -1)
    if a.shape[2] < 3:
        a = np.repeat(a[:, :, :1], 3, axis=2)
    return a[:, :, :3].astype(np.float64)


def psnr(a, b):
    """The PSNR of two RGB arrays (peak 255): inf when equal, nan when their shapes differ."""
    if a.shape != b.shape:
        return float("nan")
    mse = np.mean((a - b) ** 2)
    return float("inf") if mse == 0 else 10 * math.log10(255.0 ** 2 / mse)


def main():
    ref, images, frames = sys.argv[1], sys.argv[2], int(sys.argv[3])
    vals = []
    for i in range(frames):
        a, b = f"{ref}/frame_{i:03d}.png", f"{images}/frame_{i:03d}.png"
        if os.path.exists(a) and os.path.exists(b):
            p = psnr(rgb(a), rgb(b))
            vals.append(99.0 if p == float("inf") else p)
    if not vals:
        sys.exit(f"vtk_psnr: no frame pairs in {ref} and {images}")
    print("%.2f" % statistics.median(vals))


if __name__ == "__main__":
    main()
