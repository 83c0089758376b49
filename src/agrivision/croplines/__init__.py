"""Crop-line identification from NIR and depth (Halmetschlager, Prankl and Vincze, "Probabilistic
Near Infrared and Depth Based Crop Line Identification").

Stages:

1. :mod:`.vegetation` - plant / soil segmentation (Sec. 2.1): NIR (or ExG, NDVI) normalised,
   fused with the height above the RANSAC ground plane of the depth image (NIRD), re-projected
   onto a top-view ground grid, adaptive threshold, skeleton;
2. :mod:`.ransac` - parallel line bundles by repeated RANSAC (Sec. 2.2);
3. :mod:`.particle` - the cascaded particle filter over (r, theta) and the spacing d (Sec. 2.3);
4. :mod:`.runner` - :class:`~.runner.CropLineRunner`, every frame of a recording through 1-3
   (``agrivision rows detect``, Table 1); :mod:`.preview` - top-view overlays;
5. :mod:`.image_rows` - rows of an uncalibrated camera in the image itself, straight through one
   vanishing point; :mod:`.curved_rows` - rows that may bend (CRBD, CRDLD photos);
6. :mod:`.spectral_threshold` - red + NIR vegetation masks without depth (SAVI, CWFID).

Shared pieces live below: the ground grid, planes and the RANSAC core in
:mod:`agrivision.geometry`, the detection rate and CRDA in :mod:`agrivision.evaluation`.
"""
