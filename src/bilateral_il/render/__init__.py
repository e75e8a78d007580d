"""Videos of runs and demonstrations, and the live viewer (docs/videos.md).

``render`` replays a record's joint angles into the MuJoCo world at 30 fps, draws the pen's
ink on the paper and encodes H.264 with PyAV (the optional ``video`` extra). Nothing else in
the pipeline imports this package's rendering modules, so it runs without PyAV or OpenGL;
only :mod:`bilateral_il.gl` (no MuJoCo import) is loaded with the package.
"""
