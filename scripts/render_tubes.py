"""Renders transported yarn tubes over a CT slice, coloured by cell yarn (the README's picture).

usage: tests/python/pvrun.sh scripts/render_tubes.py RUN_DIR OUT.png

RUN_DIR is a `weavemap run` folder (export/tubes.vtp, synth/real.tif or the volume given to run).
The slice is the mid plane normal to y (the thickness); the tubes above it are drawn whole.
"""
import os
import sys

from paraview.simple import (ColorBy, GetActiveViewOrCreate, GetColorTransferFunction, Render, SaveScreenshot,
                             Show, Slice, TIFFReader, XMLPolyDataReader, Clip)


def main():
    run, out = sys.argv[1], sys.argv[2]
    tubes = XMLPolyDataReader(FileName=[os.path.join(run, "export", "tubes.vtp")])
    ct = TIFFReader(FileName=os.path.join(run, "synth", "real.tif"))
    ct.UpdatePipeline()
    (x0, x1, y0, y1, z0, z1) = ct.GetDataInformation().GetBounds()
    ymid = 0.5 * (y0 + y1)
    view = GetActiveViewOrCreate("RenderView")
    view.ViewSize = [1400, 1000]
    view.Background = [1, 1, 1]
    try:
        view.UseColorPaletteForBackground = 0
    except AttributeError:
        pass
    view.OrientationAxesVisibility = 1
    sl = Slice(Input=ct)
    sl.SliceType = "Plane"
    sl.SliceType.Origin = [0.5 * (x0 + x1), ymid, 0.5 * (z0 + z1)]
    sl.SliceType.Normal = [0, 1, 0]
    d = Show(sl, view)
    ColorBy(d, ("POINTS", "Tiff Scalars"))
    lut = GetColorTransferFunction("TiffScalars")
    lut.ApplyPreset("Grayscale", True)
    # The tubes above the slice, whole.
    clip = Clip(Input=tubes)
    clip.ClipType = "Plane"
    clip.ClipType.Origin = [0, ymid, 0]
    clip.ClipType.Normal = [0, -1, 0]
    try:
        clip.Crinkleclip = 1
    except AttributeError:
        pass
    t = Show(clip, view)
    ColorBy(t, ("POINTS", "cell_yarn"))
    tl = GetColorTransferFunction("cell_yarn")
    tl.ApplyPreset("Rainbow Uniform", True)
    tl.RescaleTransferFunction(0.0, 3.0)
    t.Specular = 0.3
    cam = view.GetActiveCamera()
    cx, cz = 0.5 * (x0 + x1), 0.5 * (z0 + z1)
    cam.SetFocalPoint(cx, ymid, cz)
    cam.SetPosition(cx + 0.9 * (x1 - x0), ymid + 1.3 * (x1 - x0), cz - 1.1 * (z1 - z0))
    cam.SetViewUp(0, 1, 0)
    view.CameraParallelProjection = 0
    Render(view)
    view.ResetCamera(False)
    Render(view)
    SaveScreenshot(out, view, ImageResolution=[1400, 1000])
    sys.stdout.flush()
    os._exit(0)


main()
